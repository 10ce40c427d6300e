"""`$readmemh` memory images of a bundle (docs/bundle-format.md section 5).

Owns: one `.hex` file per payload tensor (two's-complement hex words, C order), the combined
`weights.mem` (int16) and `bias.mem` (int32) images with `@address` lines, and a
`manifest.json` mapping tensors to word addresses. Also the parser of these files (tests and
the hdl side use it to check a round trip).
Must not: lay words out for a particular lane count (the hdl compiler owns that), import torch.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from export.bundle import Bundle, validate
from uav.files import write_text

DIGITS = {"int16": 4, "int32": 8}


def hex_words(arr: np.ndarray) -> list[str]:
    """Two's-complement lower-case hex of every element (4 digits int16, 8 digits int32)."""
    bits = 16 if arr.dtype.name == "int16" else 32
    unsigned = np.asarray(arr, dtype=np.int64).reshape(-1) & ((1 << bits) - 1)
    width = bits // 4
    return [format(int(u), f"0{width}x") for u in unsigned]


def parse_hex(lines, bits: int) -> np.ndarray:
    """Inverse of hex_words for one tensor file (ignores blank lines and // comments)."""
    vals = []
    for ln in lines:
        ln = ln.split("//")[0].strip()
        if not ln:
            continue
        u = int(ln, 16)
        vals.append(u - (1 << bits) if u >= 1 << (bits - 1) else u)
    return np.asarray(vals, dtype=np.int64)


def write_memory_images(bundle: Bundle, out_dir) -> list[Path]:
    """Write mem/<tensor>.hex, weights.mem, bias.mem and manifest.json under out_dir."""
    validate(bundle)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    images = {"int16": [], "int32": []}
    addr = {"int16": 0, "int32": 0}
    manifest = {"format": "edgeflight-ef16-mem", "bundle": bundle.name, "word_order": "C order, one word per line",
                "images": {"int16": "weights.mem", "int32": "bias.mem"}, "tensors": [], "layers": bundle.layers,
                "values": bundle.values, "inputs": bundle.inputs, "outputs": bundle.outputs}
    for name, t in bundle.tensors.items():
        words = hex_words(t)
        fname = f"{name}.hex"
        p = out / fname
        write_text(p, "\n".join(words) + "\n")
        paths.append(p)
        kind = t.dtype.name
        images[kind].append(f"@{addr[kind]:x}")
        images[kind].extend(words)
        manifest["tensors"].append({"name": name, "file": fname, "dtype": kind, "shape": list(t.shape),
                                    "frac_bits": int(bundle.tensor_frac[name]), "image": manifest["images"][kind],
                                    "base_address": addr[kind], "words": int(t.size)})
        addr[kind] += int(t.size)
    for kind, fname in manifest["images"].items():
        p = out / fname
        write_text(p, "\n".join(images[kind]) + ("\n" if images[kind] else ""))
        paths.append(p)
    mp = out / "manifest.json"
    write_text(mp, json.dumps(manifest, indent=1) + "\n")
    return paths + [mp]
