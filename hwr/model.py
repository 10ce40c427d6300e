"""The character recognizer: the Caffe LeNet structure, and its checkpoint file.

Owns: the LeNet module (conv 5x5 x20 -> max-pool 2 -> conv 5x5 x50 -> max-pool 2 ->
inner product 500 -> ReLU -> inner product 26, input 1 x 28 x 28, §2.3.2), saving and loading
the checkpoint (a plain dict: state dict + config as plain data, loadable with
torch.load(weights_only=True)), and batched top-k letter probabilities for glyph batches.

Must not: import any UAV package, or pickle code objects into checkpoints.
"""

from __future__ import annotations

import hashlib
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from hwr import ALPHABET
from hwr.errors import InputError

CHECKPOINT_FORMAT = "hwr-lenet/1"
MAX_LAYER_WIDTH = 4096  # widest layer a checkpoint may declare (refused before any allocation)


@dataclass(frozen=True)
class LeNetConfig:
    """Layer sizes of the Caffe LeNet (defaults are Caffe's `lenet_train_test.prototxt`)."""

    conv1: int = 20
    """output channels of the first 5x5 convolution"""
    conv2: int = 50
    """output channels of the second 5x5 convolution"""
    ip1: int = 500
    """width of the hidden inner-product layer"""
    n_classes: int = 26
    """letters a-z"""


class LeNet(nn.Module):
    """Caffe LeNet: (B, 1, 28, 28) glyphs in [0, 1] -> (B, 26) logits."""

    def __init__(self, config: LeNetConfig = LeNetConfig()):
        super().__init__()
        self.config = config
        self.features = nn.Sequential(
            nn.Conv2d(1, config.conv1, 5), nn.MaxPool2d(2),
            nn.Conv2d(config.conv1, config.conv2, 5), nn.MaxPool2d(2),
        )
        self.classifier = nn.Sequential(
            nn.Flatten(), nn.Linear(config.conv2 * 4 * 4, config.ip1), nn.ReLU(),
            nn.Linear(config.ip1, config.n_classes),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.classifier(self.features(x))


@dataclass
class Recognizer:
    """A trained LeNet plus the statistics the word recognizer needs from training.

    confusion[a, b] = P(recognizer output letter a | true letter b), from validation writers
    (columns sum to 1). char_width_px = T_w, the mean letter width in 28-px-high word images.
    """

    model: LeNet
    confusion: np.ndarray  # (26, 26)
    char_width_px: float  # px
    meta: dict

    @torch.inference_mode()
    def probabilities(self, glyphs: np.ndarray) -> np.ndarray:
        """Softmax letter probabilities (N, 26) for glyphs (N, 28, 28) in [0, 1]."""
        glyphs = np.asarray(glyphs, dtype=np.float32)
        if glyphs.ndim != 3 or glyphs.shape[1:] != (28, 28):
            raise InputError(f"glyphs must have shape (N, 28, 28), got {glyphs.shape}")
        if glyphs.shape[0] == 0:
            return np.zeros((0, len(ALPHABET)))
        self.model.eval()
        if not getattr(self, "_channels_last", False):  # about 3x faster convolutions on one CPU thread
            self.model.to(memory_format=torch.channels_last)
            self._channels_last = True
        x = torch.from_numpy(glyphs)[:, None].contiguous(memory_format=torch.channels_last)
        conv1, _, conv2, _ = self.model.features
        h = _max_pool2_nhwc(conv1(x))
        h = _max_pool2_nhwc(conv2(h))
        logits = self.model.classifier(h)
        return torch.softmax(logits.double(), dim=1).numpy()


def _max_pool2_nhwc(h: torch.Tensor) -> torch.Tensor:
    """nn.MaxPool2d(2) of a channels-last (N, C, H, W) tensor (even H, W): the maximum of each pair
    of columns (the two halves of a row of 2C values), then of each pair of rows (the two halves of
    a row pair): the same values, without max_pool2d's slow channels-last path on one thread."""
    n, c, hh, ww = h.shape
    v = h.permute(0, 2, 3, 1).reshape(n * hh, ww // 2, 2 * c)
    v = torch.maximum(v[:, :, :c], v[:, :, c:]).reshape(n * hh // 2, 2 * (ww // 2) * c)
    k = (ww // 2) * c
    return torch.maximum(v[:, :k], v[:, k:]).reshape(n, hh // 2, ww // 2, c).permute(0, 3, 1, 2)  # channels-last


def tensor_digest(config: dict, state_dict: dict, confusion: torch.Tensor, char_width_px: float) -> str:
    """SHA-256 over the config, every tensor (name, dtype, shape, values in logical order), the
    confusion matrix and T_w: what a checkpoint's `digest` field holds."""
    h = hashlib.sha256()
    h.update(repr(sorted(config.items())).encode())
    for name in sorted(state_dict):
        t = state_dict[name].detach().cpu().contiguous()
        h.update(f"{name}|{t.dtype}|{tuple(t.shape)}|".encode())
        h.update(t.numpy().tobytes())
    h.update(confusion.detach().cpu().double().contiguous().numpy().tobytes())
    h.update(repr(float(char_width_px)).encode())
    return h.hexdigest()


def save_checkpoint(path: str | Path, rec: Recognizer) -> None:
    """Write the recognizer as {format, config, state_dict, confusion, char_width_px, meta, digest}."""
    blob = {
        "format": CHECKPOINT_FORMAT,
        "config": asdict(rec.model.config),
        "state_dict": {k: v.detach().clone().contiguous() for k, v in rec.model.state_dict().items()},
        "confusion": torch.from_numpy(np.asarray(rec.confusion, dtype=np.float64)),
        "char_width_px": float(rec.char_width_px),
        "alphabet": ALPHABET,
        "meta": rec.meta,
    }
    blob["digest"] = tensor_digest(blob["config"], blob["state_dict"], blob["confusion"], blob["char_width_px"])
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    torch.save(blob, str(path))


def load_checkpoint(path: str | Path, allow_unverified: bool = False) -> Recognizer:
    """Read a checkpoint written by save_checkpoint (weights_only=True: no code is unpickled).

    Its fields are checked before anything is allocated, and its tensors against its `digest`
    (torch's zip reader does not check the CRCs, so a flipped byte would otherwise load as a
    changed weight). A checkpoint without a digest (written before digests) is refused unless
    allow_unverified, and then loads with one warning line on stderr.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"model file not found: {p} (run `hwr train`)")
    try:
        blob = torch.load(str(p), map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises several types for corrupt files
        raise InputError(f"model file is not a readable checkpoint: {p}: {type(exc).__name__}") from None
    if not isinstance(blob, dict) or blob.get("format") != CHECKPOINT_FORMAT:
        raise InputError(f"model file is not an {CHECKPOINT_FORMAT} checkpoint: {p}")
    missing = [k for k in ("config", "state_dict", "confusion", "char_width_px", "meta") if k not in blob]
    if missing:
        raise InputError(f"model file lacks {', '.join(missing)}: {p}")
    config = blob["config"]
    if not isinstance(config, dict) or set(config) - set(LeNetConfig.__dataclass_fields__):
        raise InputError(f"model file has a malformed config: {p}")
    if not all(isinstance(v, int) and 1 <= v <= MAX_LAYER_WIDTH for v in config.values()) \
            or config.get("n_classes", len(ALPHABET)) != len(ALPHABET):
        raise InputError(f"model file config out of range (layer widths 1..{MAX_LAYER_WIDTH}, 26 classes): {p}")
    confusion = blob["confusion"]
    if not isinstance(confusion, torch.Tensor) or tuple(confusion.shape) != (26, 26):
        raise InputError(f"model file confusion is not a 26 x 26 tensor: {p}")
    confusion = confusion.double().numpy()
    if not np.all(np.isfinite(confusion)) or np.any(confusion < 0) or np.any(confusion.sum(axis=0) <= 0):
        raise InputError(f"model file confusion must be finite, non-negative, every column positive: {p}")
    tw = blob["char_width_px"]
    if not isinstance(tw, (int, float)) or not np.isfinite(tw) or not 2.0 <= float(tw) <= 200.0:
        raise InputError(f"model file char_width_px must be a number in 2 .. 200 px: {p}")
    if not isinstance(blob["meta"], dict):
        raise InputError(f"model file meta is not a dict: {p}")
    _check_letter_stats(blob["meta"].get("letter_stats"), p)
    try:
        model = LeNet(LeNetConfig(**config))
        model.load_state_dict(blob["state_dict"])
    except (KeyError, TypeError, ValueError, RuntimeError, AttributeError) as exc:  # fields missing or mis-shaped
        raise InputError(f"model file does not hold a LeNet recognizer: {p}: {type(exc).__name__}") from None
    digest = blob.get("digest")
    if digest is None:
        if not allow_unverified:
            raise InputError(f"model file has no tensor digest (written before digests): {p}; "
                             "pass --allow-unverified to load it anyway")
        print(f"warning: model file has no tensor digest, loaded unverified: {p}", file=sys.stderr)
    elif digest != tensor_digest(config, blob["state_dict"], blob["confusion"], float(tw)):
        raise InputError(f"model file is corrupt: its tensors do not match their digest: {p}")
    if not all(torch.isfinite(t).all() for t in model.state_dict().values()):
        raise InputError(f"model file has non-finite weights: {p}")
    rec = Recognizer(model=model, confusion=confusion, char_width_px=float(tw), meta=dict(blob["meta"]))
    model.eval()
    return rec


def _check_letter_stats(ls, p: Path) -> None:
    """meta['letter_stats'], when present: per-letter arrays of 26 finite numbers (widths positive)."""
    if ls is None:
        return
    keys = ("width_mean", "width_var", "spread_var", "ink_mass", "gap_mean", "gap_var")
    if not isinstance(ls, dict) or set(ls) != set(keys):
        raise InputError(f"model file letter_stats must have exactly {', '.join(keys)}: {p}")
    for k in keys[:4]:
        v = np.asarray(ls[k], dtype=object)
        ok = v.shape == (26,) and all(isinstance(x, (int, float)) and np.isfinite(x) for x in v)
        if not ok or min(ls[k]) < (1e-6 if k in ("width_mean", "ink_mass") else 0):
            raise InputError(f"model file letter_stats.{k} must be 26 finite numbers (positive widths, masses): {p}")
    for k in keys[4:]:
        if not isinstance(ls[k], (int, float)) or not np.isfinite(ls[k]) or (k == "gap_var" and ls[k] < 0):
            raise InputError(f"model file letter_stats.{k} must be a finite number: {p}")


def default_model_path() -> Path:
    """The shipped checkpoint, package data of hwr (models/hwr_lenet.pt): found from any folder."""
    return Path(__file__).resolve().parent / "models" / "hwr_lenet.pt"
