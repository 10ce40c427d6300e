"""The project's architecture rules, read from the source with `ast` (nothing is imported):

- no import cycle among the project's modules, counting module-level and function-level
  imports alike (`import a.b`, `from a import b`, relative imports);
- the import direction of DESIGN.md: uav is the base and imports no stage; train and export
  stand on uav only (export reads checkpoint files, never train); hdl on uav and export;
  firmware_sim on uav, export and hdl; hdl and firmware_sim never import torch; hwr imports
  none of the others and none of them imports hwr;
- uav uses numpy and scipy only (deap in uav.gains, the GA);
- no source file (the packages, tests, benchmarks) is longer than 600 lines.

Dynamic imports (`importlib.import_module`, used by edgeflight_cli.main to find the command
modules) are not seen; they import only command modules, which never import main.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("uav", "train", "export", "hdl", "firmware_sim", "hwr", "edgeflight_cli")
MAX_LINES = 600

# package -> the project packages it may import (DESIGN.md; each package's docstring says it too)
ALLOWED = {
    "uav": set(),
    "train": {"uav"},
    "export": {"uav"},
    "hdl": {"uav", "export"},
    "firmware_sim": {"uav", "export", "hdl"},
    "hwr": set(),
    "edgeflight_cli": {"uav", "train", "export", "hdl", "firmware_sim"},
}
NO_TORCH = ("hdl", "firmware_sim", "uav", "export.golden", "export.bundle")  # numpy-only (the flight side)
TORCH = {"torch", "torch_pruning", "torchvision"}
UAV_THIRD_PARTY = {"numpy", "scipy"}
UAV_EXTRA = {"uav.gains": {"deap"}}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _project_files() -> dict[str, Path]:
    files = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            if "__pycache__" not in path.parts:
                files[_module_name(path)] = path
    return files


FILES = _project_files()


def _imported_names(module: str, path: Path) -> list[tuple[str, int]]:
    """Every name an import statement anywhere in the file (functions included) asks for, as
    absolute dotted names with their line: `import a.b` -> a.b; `from a import b` -> a.b
    (a submodule or a name in a); relative imports resolved against the module's package."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    names = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names += [(alias.name, node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".") if package else []
                parts = parts[: len(parts) - (node.level - 1)] if node.level > 1 else parts
                base = ".".join(parts + ([base] if base else []))
            names += [(f"{base}.{alias.name}" if base else alias.name, node.lineno) for alias in node.names]
            if node.module is None:  # `from . import x`: x is a submodule or a name of the package
                names.append((base, node.lineno))
    return names


def _resolve(name: str) -> str | None:
    """The project module that importing `name` runs: the longest dotted prefix that is one."""
    while name:
        if name in FILES:
            return name
        name = name.rpartition(".")[0]
    return None


def _graph() -> tuple[dict[str, set[str]], dict[str, list[tuple[str, int]]]]:
    graph: dict[str, set[str]] = {m: set() for m in FILES}
    raw: dict[str, list[tuple[str, int]]] = {}
    for module, path in FILES.items():
        raw[module] = _imported_names(module, path)
        for name, _ in raw[module]:
            target = _resolve(name)
            if target is not None and target != module:
                graph[module].add(target)
    return graph, raw


GRAPH, RAW = _graph()


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One concrete cycle per strongly connected component of more than one module (Tarjan)."""
    index, low, on_stack, stack, comps = {}, {}, set(), [], []
    counter = [0]

    def strong(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                comps.append(set(comp))

    limit = sys.getrecursionlimit()
    sys.setrecursionlimit(max(limit, 10 * len(graph) + 100))
    try:
        for v in sorted(graph):
            if v not in index:
                strong(v)
    finally:
        sys.setrecursionlimit(limit)
    cycles = []
    for comp in comps:  # shortest path back to the smallest member, inside the component
        start = min(comp)
        paths, frontier = {start: [start]}, [start]
        found = None
        while frontier and found is None:
            nxt = []
            for v in frontier:
                for w in sorted(graph[v] & comp):
                    if w == start:
                        found = paths[v] + [start]
                        break
                    if w not in paths:
                        paths[w] = paths[v] + [w]
                        nxt.append(w)
                if found:
                    break
            frontier = nxt
        cycles.append(found)
    return cycles


def _top(module: str) -> str:
    return module.split(".")[0]


def test_the_scan_sees_function_level_and_relative_imports(tmp_path):
    """The parser itself: a function-level `from x import y` and a relative import count."""
    pkg = tmp_path / "hdl"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    path = pkg / "probe.py"
    path.write_text("def f():\n    from hdl.sim import SimResult\n    from . import verilator\n"
                    "    from .compiler import Program\n    import export.golden\n")
    names = {n for n, _ in _imported_names("hdl.probe", path)}
    assert {"hdl.sim.SimResult", "hdl.verilator", "hdl.compiler.Program", "export.golden"} <= names
    assert _resolve("hdl.sim.SimResult") == "hdl.sim" and _resolve("export.golden") == "export.golden"
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c", "a"]]


def test_no_import_cycles():
    cycles = _cycles(GRAPH)
    for cycle in cycles:
        print("import cycle:", " -> ".join(cycle))
    assert not cycles, "import cycles: " + "; ".join(" -> ".join(c) for c in cycles)


def test_import_direction_between_packages():
    bad = []
    for module, targets in GRAPH.items():
        allowed = ALLOWED[_top(module)] | {_top(module)}
        bad += [f"{module} imports {t}" for t in sorted(targets) if _top(t) not in allowed]
    for line in bad:
        print(line)
    assert not bad, "; ".join(bad)


def test_nothing_imports_hwr_and_hwr_imports_nothing_of_the_project():
    bad = [f"{m} imports {t}" for m, ts in GRAPH.items() for t in sorted(ts)
           if (_top(t) == "hwr") != (_top(m) == "hwr")]
    assert not bad, "; ".join(bad)


def test_flight_side_never_imports_torch_or_train():
    bad = []
    for module, names in RAW.items():
        if not any(module == p or module.startswith(p + ".") for p in NO_TORCH):
            continue
        bad += [f"{module}:{line} imports {name}" for name, line in names
                if name.split(".")[0] in TORCH or _top(name) == "train"]
    assert not bad, "; ".join(bad)


def test_uav_uses_numpy_and_scipy_only():
    stdlib = set(sys.stdlib_module_names)
    bad = []
    for module, names in RAW.items():
        if _top(module) != "uav":
            continue
        ok = UAV_THIRD_PARTY | UAV_EXTRA.get(module, set()) | stdlib | {"uav", "__future__"}
        bad += [f"{module}:{line} imports {name}" for name, line in names if name.split(".")[0] not in ok]
    assert not bad, "; ".join(bad)


def _source_files() -> list[Path]:
    files = [p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")]
    files += [p for d in ("tests", "benchmarks") for p in (ROOT / d).rglob("*.py")]
    return sorted(p for p in files if "__pycache__" not in p.parts)


def test_no_source_file_over_600_lines():
    limit = MAX_LINES
    long = []
    for path in _source_files():
        with open(path, encoding="utf-8") as f:
            n = sum(1 for _ in f)
        if n > limit:
            long.append(f"{path.relative_to(ROOT)}: {n} lines")
    for line in long:
        print(line)
    assert not long, f"files over {limit} lines: " + "; ".join(long)
