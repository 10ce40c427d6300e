"""The tensor digest that checkpoints carry, so a corrupted file is refused, not exported.

Owns: `tensor_digest`, the one definition of a checkpoint's digest, written by the trainers
(train/checkpoint.py) and checked by every loader (train/checkpoint.py, export/checkpoint.py).
torch's zip reader does not check the archive's CRCs: a flipped byte in a weight loads as a
different weight. The digest is SHA-256 over the architecture config (canonical JSON) and,
for every tensor in name order, its name, dtype, shape and raw little-endian bytes.
A checkpoint without a digest (written before digests existed) is refused unless the user
allows it: `edgeflight --allow-no-digest ...` or the environment variable
EDGEFLIGHT_ALLOW_NO_DIGEST=1 (`allow_missing_digest`); it then loads with one warning line.
Must not: import torch (callers pass numpy views of their tensors).
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING

from uav.errors import InputError

if TYPE_CHECKING:
    import numpy as np

DIGEST_ALGORITHM = "sha256"
ALLOW_ENV = "EDGEFLIGHT_ALLOW_NO_DIGEST"
_allow_missing = False


def allow_missing_digest(allow: bool = True) -> None:
    """Let checkpoints without a digest load (with a warning line) in this process."""
    global _allow_missing
    _allow_missing = bool(allow)


def missing_digest_allowed() -> bool:
    return _allow_missing or os.environ.get(ALLOW_ENV, "").strip().lower() in ("1", "true", "yes")


def tensor_digest(config: Mapping, arrays: Mapping[str, np.ndarray]) -> str:
    """'sha256:<hex>' of the config and the named arrays (order of names does not matter)."""
    import numpy as np  # here, so that the CLI's start-up (which sets the digest policy) stays numpy-free

    h = hashlib.sha256()
    h.update(json.dumps(config, sort_keys=True, separators=(",", ":")).encode())
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        if a.dtype.byteorder == ">":
            a = a.astype(a.dtype.newbyteorder("<"))
        h.update(f"\0{name}\0{a.dtype.str}\0{a.shape}\0".encode())
        h.update(a.tobytes())
    return f"{DIGEST_ALGORITHM}:{h.hexdigest()}"


def verify_digest(path, want, compute: Callable[[], str]) -> None:
    """InputError (one line) if the stored digest `want` differs from compute(); a file without
    a digest (written before digests) is refused too, unless `missing_digest_allowed()`: it
    then loads with one warning line on stderr."""
    if want is None:
        if not missing_digest_allowed():
            raise InputError(f"checkpoint {path} carries no digest, so its integrity cannot be checked "
                             f"(pass --allow-no-digest or set {ALLOW_ENV}=1 to load it anyway)")
        print(f"warning: checkpoint {path} carries no digest (written before digests); its integrity is not checked",
              file=sys.stderr)
        return
    if not isinstance(want, str) or compute() != want:
        raise InputError(f"{path} is corrupt: its weights or config do not match the digest written with them")


__all__ = ["ALLOW_ENV", "DIGEST_ALGORITHM", "allow_missing_digest", "missing_digest_allowed", "tensor_digest",
           "verify_digest"]
