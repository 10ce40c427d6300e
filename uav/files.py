"""Writing a file so that nothing is lost: the one atomic-write rule of every stage.

Owns `atomic_write`: a temporary file in the target's folder, renamed over the target only
when the writer finished without an error (os.replace is atomic on one file system), so an
interrupted or failed write leaves the previous file exactly as it was and never a half file.
Used by the commands' outputs, the checkpoint writer (train/checkpoint.py), the bundle
writer (export/bundle.py) and export's ONNX, C and memory-image writers.
Must not: import anything beyond the standard library.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path in `path`'s folder (with the same suffix, so writers that pick a
    format or add a suffix by it behave) and rename it over `path` when the block ends without
    an error; on an error the temporary file is removed and `path` is left as it was. The
    folder is created if needed; the file gets the usual permissions (0666 less the umask)."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=target.suffix, dir=target.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, target)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def write_text(path: str | os.PathLike, text: str) -> Path:
    """Write `text` (UTF-8) to `path` atomically (see `atomic_write`); returns the path."""
    with atomic_write(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)


def copy_file(src: str | os.PathLike, path: str | os.PathLike) -> Path:
    """Copy `src` to `path` atomically (see `atomic_write`); returns the path."""
    with atomic_write(path) as tmp:
        shutil.copyfile(src, tmp)
    return Path(path)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


__all__ = ["atomic_write", "copy_file", "write_text"]
