"""Training the LeNet character recognizer on CPU, and its per-class top-i test accuracy.

Owns: the training configuration (one documented dataclass; defaults = the shipped model),
the augmented training stream (32 training writers per letter + optional font glyphs, fresh
random style/elastic augmentation every epoch), the loop (Adam, cosine learning rate, one
torch thread), the recognizer statistics the word recognizer needs (confusion matrix from
the 10 validation writers, mean letter width T_w from the training writers) and the test
report of Fig. 2.9 (fraction of test glyphs whose true letter is within the i highest
scores, per class). Never trains or tunes on test writers.

Must not: import any UAV package.
"""

from __future__ import annotations

import sys
import time
from dataclasses import asdict, dataclass

import numpy as np
import torch
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from torch import nn

from hwr import ALPHABET
from hwr import data as hd
from hwr.model import LeNet, LeNetConfig, Recognizer
from hwr.postprocess import letter_statistics
from hwr.synth import GAP_RANGE, MAX_LETTER_WIDTH, synth_word


@dataclass
class TrainConfig:
    """Hyperparameters of `hwr train` (defaults trained the shipped artifacts/hwr_lenet.pt)."""

    epochs: int = 30
    """passes over the augmented training stream"""
    copies_per_epoch: int = 2
    """augmented renderings of every training sample per epoch"""
    batch_size: int = 64
    """minibatch size"""
    lr: float = 2e-3
    """peak Adam learning rate (cosine decay to 0)"""
    weight_decay: float = 5e-4
    """L2 weight decay, as Caffe's LeNet solver"""
    use_fonts: bool = True
    """add glyphs of installed Debian handwriting fonts to the training stream"""
    confusion_words: int = 300
    """validation-writer words whose observations give the confusion statistics"""
    window_strings: int = 400
    """random letter strings per epoch drawn as words (training writers), from which
    T_w-wide windows centred near each letter are cut: the views the sliding window gives"""
    seed: int = 0
    """seed of augmentation, initialisation and shuffling"""
    threads: int = 1
    """torch CPU threads (the development machines share 2 cores)"""


def default_letter_stats():
    """Letter geometry of the training writers as drawn in word images (for the GMM)."""
    strokes = hd.load_strokes()
    imgs = {c: [hd.render_strokes(strokes[c][i], max_width=MAX_LETTER_WIDTH)
                for i in hd.split_indices("train")] for c in ALPHABET}
    g = np.arange(GAP_RANGE[0], GAP_RANGE[1] + 1, dtype=np.float64)
    return letter_statistics(imgs, float(g.mean()), float(g.var()))


def mean_char_width(strokes: dict) -> float:
    """T_w: mean width (px) of the training writers' letters drawn 28 px high (§2.2.3)."""
    widths = [hd.render_strokes(strokes[c][i], max_width=MAX_LETTER_WIDTH).shape[1]
              for c in ALPHABET for i in hd.split_indices("train")]
    return float(np.mean(widths))


def _epoch_images(strokes: dict, fonts: tuple, cfg: TrainConfig,
                  rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    imgs, labels = [], []
    base = []
    for k, c in enumerate(ALPHABET):
        for i in hd.split_indices("train"):
            base.append((c, i, k))
    for _ in range(cfg.copies_per_epoch):
        rendered = [(hd.render_strokes(strokes[c][i], style=hd.random_style(rng),
                                       max_width=MAX_LETTER_WIDTH), k) for c, i, k in base]
        rendered += [(g, k) for g, k in fonts]
        pool = [r for r, _ in rendered]
        for r, k in rendered:
            imgs.append(hd.augmented_glyph(r, rng, neighbours=pool))
            labels.append(k)
    return np.stack(imgs), np.asarray(labels, np.int64)


def _window_images(strokes: dict, cfg: TrainConfig, char_width: float,
                   rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    tw = int(round(char_width))
    imgs, labels = [], []
    for _ in range(cfg.window_strings):
        word = "".join(rng.choice(list(ALPHABET), size=int(rng.integers(2, 7))))
        wi = synth_word(word, rng, "train", strokes)
        for c, (a, b) in zip(word, wi.boxes):
            centre = (a + b) / 2 + rng.uniform(-0.15, 0.15) * tw
            x0 = int(round(centre - tw / 2))
            crop = wi.image[:, max(x0, 0): max(x0 + tw, 1)]
            if crop.max() <= 0.05:
                continue
            imgs.append(hd.normalize_glyph(crop))
            labels.append(ALPHABET.index(c))
    return np.stack(imgs), np.asarray(labels, np.int64)


def styled_split(strokes: dict, split: str, n_styles: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Glyphs of a split, each sample drawn plainly and in n_styles random styles."""
    rng = np.random.default_rng(seed)
    imgs, labels = [], []
    for k, c in enumerate(ALPHABET):
        for i in hd.split_indices(split):
            styles = [hd.StrokeStyle()] + [hd.random_style(rng) for _ in range(n_styles)]
            for st in styles:
                imgs.append(hd.normalize_glyph(hd.render_strokes(strokes[c][i], style=st)))
                labels.append(k)
    return np.stack(imgs), np.asarray(labels, np.int64)


def confusion_matrix(probs: np.ndarray, labels: np.ndarray, smoothing: float = 0.02) -> np.ndarray:
    """C[a, b] = mean probability the recognizer gives letter a to glyphs of true letter b.

    probs: (N, 26) softmax outputs; labels: (N,). Additive smoothing keeps every entry > 0.
    Columns sum to 1.
    """
    n = probs.shape[1]
    c = np.zeros((n, n))
    np.add.at(c.T, labels, probs)  # row b of c.T accumulates the outputs for true letter b
    c += smoothing * np.maximum(c.sum(axis=0, keepdims=True), 1.0) / n
    return c / np.maximum(c.sum(axis=0, keepdims=True), 1e-300)


def topi_per_class(probs: np.ndarray, labels: np.ndarray, max_i: int = 6) -> np.ndarray:
    """(26, max_i): fraction of glyphs of each class whose label is within the i highest scores."""
    rank = (probs > probs[np.arange(len(labels)), labels][:, None]).sum(axis=1)  # 0 = top-1
    out = np.zeros((probs.shape[1], max_i))
    for k in range(probs.shape[1]):
        r = rank[labels == k]
        out[k] = [(r < i).mean() if r.size else np.nan for i in range(1, max_i + 1)]
    return out


def observation_confusion(rec: Recognizer, n_words: int, seed: int, split: str = "val") -> np.ndarray:
    """Confusion statistics at the level of the word recognizer's observations.

    Draws n_words random dictionary words from the writers of `split`, segments them as the
    word recognizer does (segments and sliding windows), labels every observation with the
    letter whose box overlaps its columns most, and returns confusion_matrix of the
    recognizer outputs against these labels: the links of the interpretation neurons.
    """
    from hwr.segment import crop_glyphs, observations

    rng = np.random.default_rng(seed)
    words = hd.load_words()
    probs, labels = [], []
    for w in (words[int(i)] for i in rng.choice(len(words), n_words)):
        wi = synth_word(w, rng, split)
        obs = observations(wi.image, rec.char_width_px)
        glyphs, kept = crop_glyphs(wi.image, obs)
        obs = [o for o, k in zip(obs, kept) if k]
        boxes = np.array(wi.boxes)
        for o in obs:
            overlap = np.minimum(boxes[:, 1], o.x1) - np.maximum(boxes[:, 0], o.x0)
            labels.append(ALPHABET.index(w[int(np.argmax(overlap))]))
        probs.append(rec.probabilities(glyphs))
    return confusion_matrix(np.concatenate(probs), np.asarray(labels))


def train_recognizer(cfg: TrainConfig | None = None, model_config: LeNetConfig | None = None,
                     progress: bool = True) -> tuple[Recognizer, dict]:
    """Train LeNet (defaults: TrainConfig(), LeNetConfig()); returns the recognizer and a report
    (accuracies, timings, config)."""
    cfg = cfg if cfg is not None else TrainConfig()
    model_config = model_config if model_config is not None else LeNetConfig()
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    strokes = hd.load_strokes()
    fonts = hd.font_glyphs() if cfg.use_fonts else ()
    model = LeNet(model_config)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    char_width = mean_char_width(strokes)
    n_per_epoch = cfg.copies_per_epoch * (26 * len(hd.split_indices("train")) + len(fonts)) \
        + int(cfg.window_strings * 4.5)
    steps = cfg.epochs * int(np.ceil(1.2 * n_per_epoch / cfg.batch_size))  # headroom: windows vary
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=cfg.lr, total_steps=steps,
                                                pct_start=0.15, anneal_strategy="cos")
    loss_fn = nn.CrossEntropyLoss()
    val_x, val_y = styled_split(strokes, "val", 2, cfg.seed + 1)
    t0 = time.perf_counter()
    history = []
    cols = [TextColumn("[bold]hwr train"), BarColumn(), TextColumn("epoch {task.completed}/{task.total}"),
            TextColumn("{task.fields[info]}"), TimeElapsedColumn()]
    with Progress(*cols, disable=not progress, console=Console(stderr=True), transient=False,
                  redirect_stdout=False, redirect_stderr=False) as bar:
        task = bar.add_task("train", total=cfg.epochs, info="")
        for epoch in range(cfg.epochs):
            x, y = _epoch_images(strokes, fonts, cfg, rng)
            if cfg.window_strings:
                xw, yw = _window_images(strokes, cfg, char_width, rng)
                x, y = np.concatenate([x, xw]), np.concatenate([y, yw])
            order = rng.permutation(len(y))
            xt, yt = torch.from_numpy(x[order])[:, None], torch.from_numpy(y[order])
            model.train()
            total = 0.0
            for s in range(0, len(yt), cfg.batch_size):
                opt.zero_grad()
                loss = loss_fn(model(xt[s: s + cfg.batch_size]), yt[s: s + cfg.batch_size])
                loss.backward()
                opt.step()
                sched.step()
                total += float(loss.detach()) * len(yt[s: s + cfg.batch_size])
            rec = Recognizer(model, np.eye(26), 0.0, {})
            val_acc = float((rec.probabilities(val_x).argmax(1) == val_y).mean())
            history.append({"epoch": epoch + 1, "loss": total / len(yt), "val_top1": val_acc})
            bar.update(task, advance=1, info=f"loss {total / len(yt):.3f} val {val_acc:.3f}")
    train_s = time.perf_counter() - t0
    rec = Recognizer(model, np.eye(26), char_width, {})
    confusion = observation_confusion(rec, cfg.confusion_words, cfg.seed + 2)
    test_x, test_y = hd.glyph_dataset("test", strokes)
    test_probs = rec.probabilities(test_x)
    topi = topi_per_class(test_probs, test_y)
    report = {
        "train_seconds": train_s,
        "threads": cfg.threads,
        "n_train_per_epoch": n_per_epoch,
        "n_font_glyphs": len(fonts),
        "val_top1": history[-1]["val_top1"],
        "test_top1": float(np.nanmean(topi[:, 0])),
        "test_topi_mean": [float(v) for v in np.nanmean(topi, axis=0)],
        "test_topi_per_class": {c: [float(v) for v in topi[k]] for k, c in enumerate(ALPHABET)},
        "history": history,
        "train_config": asdict(cfg),
    }
    meta = {k: report[k] for k in ("train_seconds", "val_top1", "test_top1", "test_topi_mean",
                                   "n_font_glyphs", "train_config")}
    meta["test_topi_per_class"] = report["test_topi_per_class"]
    meta["letter_stats"] = default_letter_stats().to_dict()
    return Recognizer(model, confusion, char_width, meta), report


if __name__ == "__main__":  # pragma: no cover - convenience for quick experiments
    r, rep = train_recognizer(TrainConfig(epochs=int(sys.argv[1]) if len(sys.argv) > 1 else 2))
    print(rep["test_top1"], rep["test_topi_mean"], rep["train_seconds"])
