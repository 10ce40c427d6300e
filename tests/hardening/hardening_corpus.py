"""The bad-input corpus of the hardening suite: hostile files, paths and counts for every
`edgeflight` command that takes them (world, gains, export, inspect, predict, prune, demo, rtl,
fly, sitl, eval, train, sweep).

`build(folder)` writes the files under `folder` and returns the cases: each is the command
line, the files that must be left exactly as they were, and the finding it guards (if any).
Used by tests/hardening (in process and a few real processes) and by
benchmarks/bench_hardening.py (every case in its own process: wall time, peak memory).
"""

from __future__ import annotations

import json
import os
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from export.bundle import HEADER_ALIGN, MAGIC, PREAMBLE, VERSION, seal

ROOT = Path(__file__).resolve().parents[2]
ARTIFACTS = ROOT / "artifacts"
TRACKER_BUNDLE = ARTIFACTS / "tracker.ef16"
TRACKER_CKPT = ARTIFACTS / "tracker.pt"


@dataclass
class Case:
    name: str
    args: list
    keep: list = field(default_factory=list)  # files that must be byte-identical afterwards (or stay absent)
    finding: str = ""  # the finding of the hardening review it guards
    heavy: bool = False  # imports torch or runs real work before refusing (a few seconds in process)


def split_bundle(data: bytes) -> tuple[dict, bytes]:
    """A bundle's header object and payload bytes."""
    _, _, h_n, _, _, _ = PREAMBLE.unpack_from(data)
    offset = (PREAMBLE.size + h_n + HEADER_ALIGN - 1) // HEADER_ALIGN * HEADER_ALIGN
    return json.loads(data[PREAMBLE.size:PREAMBLE.size + h_n]), data[offset:]


def seal_text(text: bytes, payload: bytes) -> bytes:
    """Header text (with payload_offset already right) + payload -> bundle bytes, valid CRCs."""
    offset = (PREAMBLE.size + len(text) + HEADER_ALIGN - 1) // HEADER_ALIGN * HEADER_ALIGN
    pre = PREAMBLE.pack(MAGIC, VERSION, len(text), zlib.crc32(text), zlib.crc32(payload), len(payload))
    return pre + text + b"\0" * (offset - PREAMBLE.size - len(text)) + payload


def deep_bundle(depth: int) -> bytes:
    """The tracker bundle with `depth` nested brackets in its meta, checksums valid."""
    header, payload = split_bundle(TRACKER_BUNDLE.read_bytes())
    header["meta"] = "DEEP"
    for _ in range(3):  # payload_offset depends on the text's length
        text = json.dumps(header, separators=(",", ":")).replace('"DEEP"', "[" * depth + "]" * depth).encode()
        offset = (PREAMBLE.size + len(text) + HEADER_ALIGN - 1) // HEADER_ALIGN * HEADER_ALIGN
        if header["payload_offset"] == offset:
            break
        header["payload_offset"] = offset
    return seal_text(text, payload)


def mutated(change) -> bytes:
    """The tracker bundle with `change(header)` applied and valid checksums."""
    header, payload = split_bundle(TRACKER_BUNDLE.read_bytes())
    change(header)
    return seal(header, payload)


def _huge_input(h):  # finding 1: a 2.7 KB bundle declaring a 512^3 input, checksums valid
    first = h["layers"][0]["inputs"][0]
    h["values"][first]["shape"] = [512, 512, 512]
    for it in h["inputs"]:
        it["shape"] = [512, 512, 512]


def _huge_dims(h):  # dimensions each within 2^30, product 2^90 (overflows int64)
    first = h["layers"][0]["inputs"][0]
    h["values"][first]["shape"] = [1 << 30] * 3


def _name_is_list(h):  # finding 5: a list where a name belongs
    h["inputs"][0]["name"] = ["state"]


def _layer_input_is_list(h):
    h["layers"][0]["inputs"] = [["state"]]


def _weight_is_dict(h):
    h["layers"][0]["weight"] = {"a": 1}


def _kind_is_list(h):
    h["kind"] = ["tracker_actor"]


def _values_is_list(h):
    h["values"] = [1, 2]


def _many_layers(h):
    h["layers"] = h["layers"] * 2000


def _frac_is_string(h):
    h["values"][h["layers"][0]["output"]]["frac_bits"] = "13"


def _tensor_shape_huge(h):
    h["tensors"][0]["shape"] = [1 << 20, 1 << 20]


BUNDLE_MUTATIONS = {
    "bundle_512cubed_input": (_huge_input, "1"), "bundle_dims_product_overflow": (_huge_dims, "1"),
    "bundle_name_is_list": (_name_is_list, "5"), "bundle_layer_input_is_list": (_layer_input_is_list, "5"),
    "bundle_weight_is_object": (_weight_is_dict, "5"), "bundle_kind_is_list": (_kind_is_list, "5"),
    "bundle_values_is_list": (_values_is_list, "5"), "bundle_8000_layers": (_many_layers, "1"),
    "bundle_frac_bits_string": (_frac_is_string, ""), "bundle_tensor_shape_huge": (_tensor_shape_huge, "1"),
}


def bundle_files(folder: Path) -> dict:
    """name -> path of every bad bundle: valid-CRC mutations, deep nesting, truncations, a bit
    flip in every preamble field and in the header text."""
    good = TRACKER_BUNDLE.read_bytes()
    files = {}

    def put(name, data):
        p = folder / f"{name}.ef16"
        p.write_bytes(data)
        files[name] = p

    for name, (change, _) in BUNDLE_MUTATIONS.items():
        put(name, mutated(change))
    put("bundle_100k_nested_brackets", deep_bundle(100_000))
    put("bundle_100_nested_brackets", deep_bundle(100))
    for n in (0, 7, 31, 32, 200, len(good) // 2, len(good) - 1):
        put(f"bundle_truncated_{n}", good[:n])
    put("bundle_trailing_byte", good + b"\0")
    fields = ("magic", "version", "header_nbytes", "header_crc32", "payload_crc32", "payload_nbytes")
    offsets = (0, 8, 12, 16, 20, 24)
    for fname, at in zip(fields, offsets):
        data = bytearray(good)
        data[at + (3 if fname != "magic" else 0)] ^= 0x40
        put(f"bundle_flip_{fname}", bytes(data))
    _, _, h_n, _, _, _ = PREAMBLE.unpack_from(good)
    for frac in (0.1, 0.5, 0.9):
        data = bytearray(good)
        data[PREAMBLE.size + int(frac * h_n)] ^= 0x01
        put(f"bundle_flip_header_{int(frac * 100)}pct", bytes(data))
    data = bytearray(good)
    data[-3] ^= 0x10
    put("bundle_flip_payload", bytes(data))
    return files


def npz_files(folder: Path, dim: int) -> dict:
    """Bad input arrays for a model with one input 'state' of `dim` features."""
    files = {}
    arrays = {
        "npz_nan": {"state": np.full((4, dim), np.nan)},
        "npz_inf": {"state": np.full((4, dim), np.inf)},
        "npz_zero_rows": {"state": np.zeros((0, dim))},
        "npz_scalar": {"state": np.array(3.0)},
        "npz_wrong_width": {"state": np.zeros((4, dim + 1))},
        "npz_strings": {"state": np.array(["a", "b"])},
        "npz_complex": {"state": np.zeros((4, dim), complex)},
        "npz_wrong_name": {"x": np.zeros((4, dim))},
        "npz_empty_archive": {},
    }
    for name, arr in arrays.items():
        p = folder / f"{name}.npz"
        np.savez(p, **arr)
        files[name] = p
    bomb = folder / "npz_decompression_bomb.npz"
    write_zero_bomb(bomb, "state", (900_000, dim))
    files["npz_decompression_bomb"] = bomb
    for name, data in (("npz_empty_file", b""), ("npz_truncated", (folder / "npz_nan.npz").read_bytes()[:60]),
                       ("npz_not_zip", b"hello world\n")):
        p = folder / f"{name}.npz"
        p.write_bytes(data)
        files[name] = p
    return files


def write_zero_bomb(path: Path, name: str, shape: tuple) -> None:
    """An .npz whose one float64 array of `shape` is all zeros: ~0.1 % of its size on disk,
    streamed into the zip in chunks (the array is never held in memory)."""
    header = np.lib.format.header_data_from_array_1_0(np.zeros((1,) * len(shape)))
    header["shape"] = tuple(shape)
    chunk = bytes(1 << 20)
    total = int(np.prod(shape)) * 8
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z, z.open(f"{name}.npy", "w", force_zip64=True) as f:
        np.lib.format.write_array_header_1_0(f, header)
        for start in range(0, total, len(chunk)):
            f.write(chunk[:min(len(chunk), total - start)])


def flipped_checkpoint(folder: Path) -> Path:
    """finding 2: the shipped tracker checkpoint with one byte of a weight flipped (torch's zip
    reader checks no CRC: it would load as a different weight)."""
    import torch

    data = bytearray(TRACKER_CKPT.read_bytes())
    sd = torch.load(TRACKER_CKPT, weights_only=True)["state_dict"]
    w = next(v for k, v in sd.items() if k.endswith("weight"))
    raw = w.numpy().tobytes()
    at = bytes(data).find(raw)
    assert at > 0, "weight bytes not found in the checkpoint archive"
    data[at + 3] ^= 0x42
    p = folder / "tracker_flipped.pt"
    p.write_bytes(bytes(data))
    return p


def no_digest_checkpoint(folder: Path) -> Path:
    import torch

    data = torch.load(TRACKER_CKPT, weights_only=True)
    del data["digest"]
    p = folder / "tracker_no_digest.pt"
    torch.save(data, p)
    return p


def build(folder: Path) -> list[Case]:
    """Write the corpus under `folder`; the cases over it."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    good = folder / "good.npz"
    np.savez(good, marker=np.arange(5))  # an existing output every case must leave alone
    a_file = folder / "a_file"
    a_file.write_text("not a folder\n")
    long_name = folder / ("n" * 300 + ".npz")
    cases: list[Case] = []
    bundles = bundle_files(folder)
    finding = {name: f for name, (_, f) in BUNDLE_MUTATIONS.items()}
    finding["bundle_100k_nested_brackets"] = "5"
    state_dim = 42
    ok_inputs = folder / "ok_inputs.npz"
    np.savez(ok_inputs, state=np.zeros((4, state_dim)))
    for name, p in bundles.items():
        cases.append(Case(f"inspect/{name}", ["inspect", str(p)], finding=finding.get(name, "")))
        cases.append(Case(f"predict/{name}", ["predict", str(p), str(ok_inputs), "--out", str(good)], keep=[good],
                          finding=finding.get(name, "")))
    for name, p in npz_files(folder, state_dim).items():
        cases.append(Case(f"predict/{name}", ["predict", str(TRACKER_BUNDLE), str(p), "--out", str(good)],
                          keep=[good]))
    predict_base = ["predict", str(TRACKER_BUNDLE), str(ok_inputs)]
    cases += [
        Case("predict/out_under_a_file", predict_base + ["--out", str(a_file / "o.npz")], keep=[a_file], finding="6"),
        Case("predict/out_is_a_folder", predict_base + ["--out", str(folder)], finding="6"),
        Case("predict/out_300_char_name", predict_base + ["--out", str(long_name)], keep=[long_name], finding="6"),
        Case("predict/out_wrong_suffix", predict_base + ["--out", str(folder / "o.txt")], finding="6"),
        Case("predict/unknown_engine", predict_base + ["--out", str(good), "--engine", "gpu"], keep=[good]),
        Case("predict/missing_bundle", ["predict", str(folder / "nope.ef16"), str(ok_inputs), "--out", str(good)],
             keep=[good]),
        Case("predict/bundle_is_a_folder", ["predict", str(folder), str(ok_inputs), "--out", str(good)], keep=[good]),
    ]
    plot_bad = folder / "bad.xyz"
    out_dir = folder / "export_out"
    cases += [
        Case("world/plot_bad_format_keeps_out", ["world", "--scenarios", "2", "--out", str(good), "--plot",
                                                 str(plot_bad)], keep=[good, plot_bad], finding="4"),
        Case("world/size_3000", ["world", "--size", "3000", "--out", str(good)], keep=[good], finding="7"),
        Case("world/scenarios_1e11", ["world", "--scenarios", "100000000000", "--out", str(good)], keep=[good],
             finding="7"),
        Case("world/scenarios_float_text", ["world", "--scenarios", "1e11"], finding="7"),
        Case("world/cells_over_limit", ["world", "--scenarios", "1000", "--size", "64", "--out", str(good)],
             keep=[good], finding="7"),
        Case("world/out_under_a_file", ["world", "--scenarios", "2", "--out", str(a_file / "w.npz")], keep=[a_file],
             finding="6"),
        Case("world/out_300_char_name", ["world", "--scenarios", "2", "--out", str(long_name)], keep=[long_name],
             finding="6"),
        Case("world/out_is_a_folder", ["world", "--scenarios", "2", "--out", str(folder)], finding="6"),
        Case("world/out_not_npz", ["world", "--scenarios", "2", "--out", str(folder / "w.txt")], finding="6"),
        Case("world/plot_same_as_out", ["world", "--scenarios", "2", "--out", str(folder / "same.png"), "--plot",
                                        str(folder / "same.png")]),
        Case("world/obstacles_malformed", ["world", "--obstacles", "5-x", "--out", str(good)], keep=[good]),
        Case("world/size_negative", ["world", "--size", "-5"]),
        Case("gains/population_1e12", ["gains", "--population", "1000000000000", "--out", str(good)], keep=[good],
             finding="7"),
        Case("gains/evaluations_over_limit", ["gains", "--population", "5000", "--generations", "5000"],
             finding="7"),
        Case("gains/out_under_a_file", ["gains", "--out", str(a_file / "g.npz")], keep=[a_file], finding="6"),
        Case("gains/out_300_char_name", ["gains", "--out", str(long_name)], keep=[long_name], finding="6"),
        Case("world/seed_negative", ["world", "--seed", "-1", "--scenarios", "2", "--out", str(good)], keep=[good]),
        Case("gains/seed_negative", ["gains", "--seed", "-1", "--out", str(good)], keep=[good]),
        Case("export/seed_negative", ["export", str(TRACKER_CKPT), "--out", str(out_dir), "--seed", "-1"],
             keep=[out_dir]),
        Case("usage/unknown_option", ["world", "--bogus"]),
        Case("usage/unknown_command", ["no-such-command"]),
        Case("usage/bad_limit_name", ["--limit", "nonsense=3", "world"]),
        Case("usage/bad_limit_value", ["--limit", "world_size=-1", "world"]),
        Case("demo/out_is_a_file", ["demo", "--out", str(a_file)], keep=[a_file], finding="6"),
        Case("demo/out_under_a_file", ["demo", "--out", str(a_file / "d")], keep=[a_file], finding="6"),
    ]
    cases += [
        Case("export/flipped_weight_byte", ["export", str(flipped_checkpoint(folder)), "--out", str(out_dir)],
             keep=[out_dir], finding="2", heavy=True),
        Case("export/no_digest_refused", ["export", str(no_digest_checkpoint(folder)), "--out", str(out_dir)],
             keep=[out_dir], finding="2", heavy=True),
        Case("export/out_is_a_file", ["export", str(TRACKER_CKPT), "--out", str(a_file)], keep=[a_file],
             finding="6"),
        Case("export/out_under_a_file", ["export", str(TRACKER_CKPT), "--out", str(a_file / "x")], keep=[a_file],
             finding="6"),
        Case("export/out_300_char_name", ["export", str(TRACKER_CKPT), "--out", str(folder / ("d" * 300))],
             finding="6"),
        Case("export/samples_huge", ["export", str(TRACKER_CKPT), "--out", str(out_dir), "--samples",
                                     "100000000000"], keep=[out_dir], finding="7"),
        Case("export/calib_nan", ["export", str(TRACKER_CKPT), "--out", str(out_dir), "--calib",
                                  str(folder / "npz_nan.npz")], keep=[out_dir], heavy=True),
        Case("export/calib_zero_rows", ["export", str(TRACKER_CKPT), "--out", str(out_dir), "--calib",
                                        str(folder / "npz_zero_rows.npz")], keep=[out_dir], heavy=True),
        Case("export/calib_bomb", ["export", str(TRACKER_CKPT), "--out", str(out_dir), "--calib",
                                   str(folder / "npz_decompression_bomb.npz")], keep=[out_dir]),
        Case("export/model_is_a_bundle", ["export", str(TRACKER_BUNDLE), "--out", str(out_dir)], keep=[out_dir],
             heavy=True),
        Case("export/model_truncated", ["export", str(bundles["bundle_truncated_200"]), "--out", str(out_dir)],
             keep=[out_dir], heavy=True),
        Case("export/headroom_nan", ["export", str(TRACKER_CKPT), "--out", str(out_dir), "--headroom", "nan"],
             keep=[out_dir]),
        Case("export/headroom_inf", ["export", str(TRACKER_CKPT), "--out", str(out_dir), "--headroom", "inf"],
             keep=[out_dir]),
        Case("export/headroom_below_1", ["export", str(TRACKER_CKPT), "--out", str(out_dir), "--headroom", "0.5"],
             keep=[out_dir]),
        Case("export/unknown_format", ["export", str(TRACKER_CKPT), "--out", str(out_dir), "--formats", "ef16,xyz"],
             keep=[out_dir]),
        Case("prune/tracker_out_under_a_file", ["prune", "tracker", "--from", str(TRACKER_CKPT), "--ratios",
                                                "net.0=0.5", "--out", str(a_file / "p.pt")], keep=[a_file],
             finding="6"),
        Case("prune/tracker_out_300_char_name", ["prune", "tracker", "--from", str(TRACKER_CKPT), "--ratios",
                                                 "net.0=0.5", "--out", str(folder / ("p" * 300 + ".pt"))],
             finding="6"),
        Case("prune/planner_out_is_a_folder", ["prune", "planner", "--from", str(ARTIFACTS / "planner.pt"),
                                               "--out", str(folder)], finding="6"),
        Case("prune/tracker_ratio_nan", ["prune", "tracker", "--from", str(TRACKER_CKPT), "--ratios", "net.0=nan",
                                         "--out", str(folder / "pr.pt")], keep=[folder / "pr.pt"], heavy=True),
        Case("prune/tracker_flipped_checkpoint", ["prune", "tracker", "--from", str(folder / "tracker_flipped.pt"),
                                                  "--ratios", "net.0=0.5", "--out", str(folder / "pr.pt")],
             keep=[folder / "pr.pt"], finding="2", heavy=True),
    ]
    tracker_bundle = str(TRACKER_BUNDLE)
    cases += [  # the other commands that read bundles, checkpoints, scenario files, specs and keys
        Case("rtl/compile_512cubed_input", ["rtl", "compile", str(bundles["bundle_512cubed_input"])], finding="1"),
        Case("rtl/verify_512cubed_input", ["rtl", "verify", str(bundles["bundle_512cubed_input"])], finding="1"),
        Case("rtl/verify_100k_nested_brackets", ["rtl", "verify", str(bundles["bundle_100k_nested_brackets"])],
             finding="5"),
        Case("rtl/verify_name_is_list", ["rtl", "verify", str(bundles["bundle_name_is_list"])], finding="5"),
        Case("rtl/verify_vectors_1e11", ["rtl", "verify", tracker_bundle, "-k", "100000000000"], finding="7"),
        Case("rtl/verilog_out_under_a_file", ["rtl", "verilog", tracker_bundle, "--out", str(a_file / "v")],
             keep=[a_file], finding="6"),
        Case("fly/planner_512cubed_input", ["fly", "--planner", str(bundles["bundle_512cubed_input"])], finding="1"),
        Case("fly/empty_signing_key", ["fly", "--signing-key", ""], finding="9"),
        Case("sitl/duration_nan", ["sitl", "--duration", "nan"], finding="3"),
        Case("sitl/empty_signing_key", ["sitl", "--signing-key", ""], finding="9"),
        Case("eval/planner_scenarios_1e11", ["eval", "planner", "--planner", "astar", "--scenarios", "100000000000"],
             finding="7"),
        Case("eval/planner_scenario_file_not_zip", ["eval", "planner", "--planner", "astar", "--scenario-file",
                                                    str(folder / "npz_not_zip.npz")]),
        Case("eval/planner_scenario_file_no_grids", ["eval", "planner", "--planner", "astar", "--scenario-file",
                                                     str(folder / "npz_nan.npz")]),
        Case("eval/planner_model_of_another_kind", ["eval", "planner", "--model", str(TRACKER_CKPT),
                                                    "--scenarios", "5"], heavy=True),
        Case("eval/tracker_flipped_checkpoint", ["eval", "tracker", "--model", str(folder / "tracker_flipped.pt"),
                                                 "--trajectories", "4"], finding="2", heavy=True),
        Case("eval/tracker_no_digest", ["eval", "tracker", "--model", str(folder / "tracker_no_digest.pt"),
                                        "--trajectories", "4"], finding="2", heavy=True),
        Case("train/tracker_out_under_a_file", ["train", "tracker", "--out", str(a_file / "t.pt")], keep=[a_file],
             finding="6"),
        Case("train/tracker_curves_not_png", ["train", "tracker", "--out", str(folder / "t.pt"), "--curves",
                                              str(folder / "c.xyz")], keep=[folder / "t.pt"], finding="6"),
        Case("train/planner_out_under_a_file", ["train", "planner", "--out", str(a_file / "p")], keep=[a_file],
             finding="6"),
        Case("sweep/missing_spec", ["sweep", str(folder / "nope.yaml")]),
        Case("sweep/spec_not_a_mapping", ["sweep", str(a_file)], keep=[a_file]),
        Case("prune/planner_from_a_bundle", ["prune", "planner", "--from", str(TRACKER_BUNDLE), "--out",
                                             str(folder / "pp.pt")], keep=[folder / "pp.pt"], heavy=True),
    ]
    return cases


def snapshot(paths) -> dict:
    """What each path holds now (bytes of a file, the listing of a folder, None if absent)."""
    out = {}
    for p in paths:
        p = Path(p)
        try:
            out[str(p)] = sorted(os.listdir(p)) if p.is_dir() else p.read_bytes()
        except OSError:  # absent, or a name the file system cannot hold
            out[str(p)] = None
    return out


__all__ = ["Case", "build", "deep_bundle", "mutated", "seal_text", "snapshot", "split_bundle"]
