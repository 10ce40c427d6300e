"""Training the LeNet character recognizer on CPU, and its per-class top-i test accuracy.

Owns: the training configuration (one documented dataclass; defaults = the shipped model's first stage),
the augmented training stream (every training letter of the three sources + optional font
glyphs, fresh random pens every epoch, word views and lattice-span views of composed words;
hwr.trainset), the loop (Adam, cosine learning rate, one
torch thread), the recognizer statistics the word recognizer needs (confusion matrix from
the 10 validation writers, mean letter width T_w from the training writers) and the test
report of Fig. 2.9 (fraction of test glyphs whose true letter is within the i highest
scores, per class). Never trains or tunes on test writers (the model-selection check on
validation-writer words is hwr.evaluate.validation_words).

Must not: import any UAV package.
"""

from __future__ import annotations

import copy
import time
from dataclasses import asdict, dataclass

import numpy as np
import torch
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from torch import nn

from hwr import ALPHABET
from hwr import data as hd
from hwr import trainset as ts
from hwr.model import LeNet, LeNetConfig, Recognizer
from hwr.postprocess import letter_statistics
from hwr.synth import GAP_RANGE, MAX_LETTER_WIDTH


@dataclass
class TrainConfig:
    """Hyperparameters of `hwr train` (defaults: the first stage of the shipped hwr/models/hwr_lenet.pt,
    which is that model fine-tuned with init_model, epochs=2, lr=5e-4, lattice_components=True,
    seed=3; docs/hwr-training.md)."""

    epochs: int = 3
    """passes over the augmented training stream"""
    real_copies: int = 2
    """renderings per epoch of every real training letter (omniglot_latin, emnist_sample); Chars74K
    samples and font glyphs are drawn once per epoch"""
    batch_size: int = 64
    """minibatch size"""
    lr: float = 2e-3
    """peak Adam learning rate (cosine decay to 0)"""
    weight_decay: float = 5e-4
    """L2 weight decay, as Caffe's LeNet solver"""
    use_fonts: bool = True
    """add glyphs of installed Debian handwriting fonts to the training stream"""
    confusion_words: int = 100
    """validation-writer words per letter source whose observations give the confusion statistics"""
    window_strings: int = 100
    """random letter strings per epoch composed from training letters with one pen each, from
    which T_w-wide windows near each letter and Algorithm 1 segments are cut (the word views)"""
    lattice_words: int = 600
    """dictionary words per epoch, each composed from the training letters of one source, whose
    over-segmentation lattice spans, cropped as recognition crops them, are trained on
    (hwr.trainset.lattice_views); 0: none (docs/hwr-training.md)"""
    spans_per_word: int = 40
    """at most this many lattice spans per composed word"""
    lattice_components: bool = False
    """lattice views over the lattice with the component cuts (hwr.segment.component_cuts, which
    recognition uses); False: without them, as the shipped model's first stage was trained"""
    lattice_mask_p: float = 0.0
    """share of the lattice-view words whose spans are cropped with the neighbours' ink components
    masked out (hwr.segment.span_glyphs with mask); the others unmasked, so the model reads both
    crops; 0: never, as the shipped model was trained"""
    init_model: str = ""
    """a checkpoint whose LeNet weights start the training (fine-tuning; its layer sizes are
    used); "": random initialisation"""
    seed: int = 0
    """seed of augmentation, initialisation and shuffling"""
    threads: int = 1
    """torch CPU threads (the development machines share 2 cores)"""
    checkpoint_every: int = 0
    """with partial_out: save the model every this many epochs (0: never)"""
    partial_out: str = ""
    """where the partial checkpoints go"""


def default_letter_stats():
    """Letter geometry of the training writers as drawn in word images (for the GMM)."""
    strokes = hd.load_strokes()
    imgs = {c: [hd.render_strokes(strokes[c][i], max_width=MAX_LETTER_WIDTH)
                for i in hd.split_indices("train")] for c in ALPHABET}
    g = np.arange(GAP_RANGE[0], GAP_RANGE[1] + 1, dtype=np.float64)
    return letter_statistics(imgs, float(g.mean()), float(g.var()))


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


def train_recognizer(cfg: TrainConfig | None = None, model_config: LeNetConfig | None = None,
                     progress: bool = True) -> tuple[Recognizer, dict]:
    """Train LeNet (defaults: TrainConfig(), LeNetConfig()); returns the recognizer and a report
    (accuracies, timings, config)."""
    cfg = cfg if cfg is not None else TrainConfig()
    model_config = model_config if model_config is not None else LeNetConfig()
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    fonts = hd.font_glyphs() if cfg.use_fonts else ()
    fonts = tuple((np.pad(g, 2), k) for g, k in fonts)
    pool = ts.letter_pool("train")
    pool_by_class = ts.by_class(pool)
    source_pools = [ts.by_class([p for p in pool if p[2] == src]) for src in ts.SOURCES]
    if cfg.init_model:
        from hwr.model import load_checkpoint

        model = load_checkpoint(cfg.init_model).model
        model_config = model.config
    else:
        model = LeNet(model_config)
    model.train()
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    char_width = ts.mean_char_width(pool)
    n_real = sum(src != "chars74k" for _, _, src in pool)
    n_per_epoch = (len(pool) + (cfg.real_copies - 1) * n_real + len(fonts) + int(cfg.window_strings * 6)
                   + cfg.lattice_words * cfg.spans_per_word)
    words = hd.load_words() if cfg.lattice_words else []
    steps = cfg.epochs * int(np.ceil(1.3 * n_per_epoch / cfg.batch_size))  # headroom: views vary
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=cfg.lr, total_steps=steps,
                                                pct_start=0.15, anneal_strategy="cos")
    loss_fn = nn.CrossEntropyLoss(reduction="none")
    vrng = np.random.default_rng(cfg.seed + 1)
    val_pool = ts.letter_pool("val")
    val_x = np.stack([ts.glyph(img, vrng) for img, _, _ in val_pool])
    val_y = np.asarray([k for _, k, _ in val_pool], np.int64)
    t0 = time.perf_counter()
    history = []
    cols = [TextColumn("[bold]hwr train"), BarColumn(), TextColumn("epoch {task.completed}/{task.total}"),
            TextColumn("{task.fields[info]}"), TimeElapsedColumn()]
    with Progress(*cols, disable=not progress, console=Console(stderr=True), transient=False,
                  redirect_stdout=False, redirect_stderr=False) as bar:
        task = bar.add_task("train", total=cfg.epochs, info="")
        for epoch in range(cfg.epochs):
            x, y = ts.epoch_glyphs(pool, fonts, rng, cfg.real_copies)
            wt = np.ones(len(y), np.float32)
            if cfg.window_strings:
                xw, yw = ts.word_views(pool_by_class, cfg.window_strings, char_width, rng)
                x, y = np.concatenate([x, xw]), np.concatenate([y, yw])
                wt = np.concatenate([wt, np.ones(len(yw), np.float32)])
            if cfg.lattice_words:
                xl, yl, wl = ts.lattice_views(source_pools, cfg.lattice_words, char_width, rng, words,
                                              cfg.spans_per_word, components=cfg.lattice_components,
                                              mask_p=cfg.lattice_mask_p)
                x, y, wt = np.concatenate([x, xl]), np.concatenate([y, yl]), np.concatenate([wt, wl])
            order = rng.permutation(len(y))
            xt, yt = torch.from_numpy(x[order])[:, None], torch.from_numpy(y[order])
            wtt = torch.from_numpy(wt[order])
            model.train()
            total = 0.0
            for s in range(0, len(yt), cfg.batch_size):
                if sched.last_epoch + 1 >= steps:
                    break
                opt.zero_grad()
                wb = wtt[s: s + cfg.batch_size]
                loss = (loss_fn(model(xt[s: s + cfg.batch_size]), yt[s: s + cfg.batch_size]) * wb).sum() / wb.sum()
                loss.backward()
                opt.step()
                sched.step()
                total += float(loss.detach()) * len(yt[s: s + cfg.batch_size])
            # a copy: Recognizer.probabilities converts its model's parameters inside inference mode
            rec = Recognizer(copy.deepcopy(model), np.eye(26), 0.0, {})
            val_acc = float((rec.probabilities(val_x).argmax(1) == val_y).mean())
            history.append({"epoch": epoch + 1, "loss": total / len(yt), "val_top1": val_acc,
                            "n_images": int(len(yt)), "seconds": time.perf_counter() - t0})
            bar.update(task, advance=1, info=f"loss {total / len(yt):.3f} val {val_acc:.3f}")
            if cfg.checkpoint_every and (epoch + 1) % cfg.checkpoint_every == 0 and cfg.partial_out:
                from hwr.model import save_checkpoint
                save_checkpoint(cfg.partial_out, Recognizer(model, np.eye(26), char_width, {"epoch": epoch + 1}))
    train_s = time.perf_counter() - t0
    rec = Recognizer(model, np.eye(26), char_width, {})
    cx, cy = ts.validation_observations(char_width, cfg.confusion_words, cfg.seed + 2)
    confusion = confusion_matrix(rec.probabilities(cx), cy)
    test = {}
    for src in ts.SOURCES:  # the LeNet alone on the test writers' letters, as drawn (no random pen)
        tp = ts.letter_pool("test", (src,))
        tx = np.stack([ts.glyph(img, None) for img, _, _ in tp])
        ty = np.asarray([k for _, k, _ in tp], np.int64)
        test[src] = (rec.probabilities(tx), ty)
    topi = topi_per_class(*test["chars74k"])
    report = {
        "train_seconds": train_s,
        "threads": cfg.threads,
        "n_train_per_epoch": n_per_epoch,
        "n_font_glyphs": len(fonts),
        "n_train_letters": {src: sum(s == src for _, _, s in pool) for src in ts.SOURCES},
        "char_width_px": char_width,
        "val_top1": history[-1]["val_top1"],
        "test_top1": float(np.nanmean(topi[:, 0])),
        "test_top1_by_source": {src: float((p.argmax(1) == y).mean()) for src, (p, y) in test.items()},
        "test_topi_mean": [float(v) for v in np.nanmean(topi, axis=0)],
        "test_topi_per_class": {c: [float(v) for v in topi[k]] for k, c in enumerate(ALPHABET)},
        "history": history,
        "train_config": asdict(cfg),
    }
    meta = {k: report[k] for k in ("train_seconds", "val_top1", "test_top1", "test_topi_mean",
                                   "test_top1_by_source", "n_train_letters", "n_font_glyphs", "train_config")}
    meta["test_topi_per_class"] = report["test_topi_per_class"]
    meta["letter_stats"] = default_letter_stats().to_dict()
    meta["normalized_ink"] = True  # trained on hwr.pens.normalize_ink'd glyphs
    return Recognizer(model, confusion, char_width, meta), report
