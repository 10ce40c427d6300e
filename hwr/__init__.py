"""Handwritten word recognition: LeNet + recurrent belief propagation over a dictionary trie.

This package is the dissertation's chapter 2, shipped as its own distribution (hwr/pyproject.toml;
the trained model and the dictionary are package data). It owns the character data pipeline
(Chars74K pen strokes, the real letter sets and their writer splits, random pens and the
recognition-time ink normalization, optional Debian handwriting-font glyphs), synthetic and
composed word images (§2.3.1), the Caffe-LeNet character recognizer, the local peak-finder
segmentation and sliding window (§2.2.1-2.2.3), the dictionary trie, the belief network of
eq. 2.1 and the recursion variant (§2.2.3-2.2.4), the pre- and post-processing constraints
(§2.2.5), the grammar-graph and lexicon-search baselines, the evaluation and the `hwr`
command line.

It must not import any of the UAV packages (uav, train, export, hdl, firmware_sim), and
none of them imports it. Its only heavy dependency is torch (CPU is enough).
"""

ALPHABET = "abcdefghijklmnopqrstuvwxyz"
"""The 26 classes, in class-index order."""
