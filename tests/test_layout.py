"""The package's layout: no import circles, the store below the voxelizer, small files
and functions, and no reaching into another object's private attributes in the
voxelizer.  Read from the source (imports inside functions included), nothing run.
"""

from __future__ import annotations

import ast
from pathlib import Path

from conftest import ROOT

PKG = ROOT / "src" / "igavox"

#: functions allowed past the length limit, with the reason
LONG_FUNCTIONS = {
    # the ray caster's per-sample hot path, written out in one function on purpose
    # (its docstring says why: a numba call that passes arrays costs two atomic
    # reference-count updates per array)
    ("render/kernels.py", "render_tiles"),
}
MAX_FUNCTION_LINES = 150
MAX_FILE_LINES = 600


def _modules() -> dict[str, Path]:
    out = {}
    for p in PKG.rglob("*.py"):
        parts = list(p.relative_to(PKG.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


def _resolve(module: str, path: Path, level: int, name: str | None) -> str:
    base = module.split(".")
    if path.name != "__init__.py":
        base = base[:-1]
    if level > 1:
        base = base[:len(base) - (level - 1)]
    return ".".join(base + ([name] if name else []))


def import_graph() -> dict[str, set[str]]:
    """Module -> igavox modules it imports (a ``from pkg import sub`` of a submodule
    counts as importing the submodule, not the package)."""
    mods = _modules()
    graph = {m: set() for m in mods}
    for mod, path in mods.items():
        for node in ast.walk(ast.parse(path.read_text())):
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = (_resolve(mod, path, node.level, node.module) if node.level
                        else node.module or "")
                for a in node.names:
                    sub = f"{base}.{a.name}"
                    targets.append(sub if sub in mods else base)
            for t in targets:
                while t and t not in mods:      # igavox.x.y.attribute -> igavox.x.y
                    t = t.rpartition(".")[0]
                if t and t != mod and t.startswith("igavox"):
                    graph[mod].add(t)
    return graph


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))
    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_the_circle_finder_finds_a_circle():
    assert circles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert circles({"a": {"b"}, "b": set()}) == []


def test_no_import_circles():
    assert circles(import_graph()) == []


def test_the_store_imports_nothing_from_the_voxelizer():
    graph = import_graph()
    reach, todo = set(), [m for m in graph if m.startswith("igavox.store")]
    while todo:
        m = todo.pop()
        for t in graph[m]:
            if t not in reach:
                reach.add(t)
                todo.append(t)
    assert sorted(m for m in reach if m.startswith("igavox.voxelize")) == []


def test_files_and_functions_are_small():
    long_files, long_functions = [], []
    for p in sorted(PKG.rglob("*")):
        if p.suffix not in (".py", ".js"):
            continue
        n = len(p.read_text().splitlines())
        if n > MAX_FILE_LINES:
            long_files.append(f"{p.relative_to(PKG)}: {n} lines")
        if p.suffix != ".py":
            continue
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                length = node.end_lineno - node.lineno + 1
                key = (p.relative_to(PKG).as_posix(), node.name)
                if length > MAX_FUNCTION_LINES and key not in LONG_FUNCTIONS:
                    long_functions.append(f"{key[0]}:{node.lineno} {node.name}: {length}")
    assert long_files == [] and long_functions == []


def test_the_voxelizer_touches_no_other_objects_privates():
    """In voxelize/, ``obj._name`` only on ``self``/``cls`` or a module."""
    allowed = {("voxelize/cuda/kernels.py", "_ary"),   # numba's device array internals
               ("voxelize/slabs.py", "_replace")}      # a NamedTuple's public copy-with
    bad = []
    for p in sorted((PKG / "voxelize").rglob("*.py")):
        tree = ast.parse(p.read_text())
        modules = {(a.asname or a.name).split(".")[0] for n in ast.walk(tree)
                   if isinstance(n, (ast.Import, ast.ImportFrom)) for a in n.names}
        for n in ast.walk(tree):
            if (isinstance(n, ast.Attribute) and n.attr.startswith("_")
                    and not n.attr.startswith("__")):
                v = n.value
                if isinstance(v, ast.Name) and (v.id in ("self", "cls") or v.id in modules):
                    continue
                if (p.relative_to(PKG).as_posix(), n.attr) in allowed:
                    continue
                bad.append(f"{p.relative_to(PKG)}:{n.lineno}: {ast.unparse(n)}")
    assert bad == []


def test_cpu_and_cuda_ray_stages_share_one_interface():
    """The Voxelizer calls the same methods, with the same parameters, on either backend."""
    import inspect

    from igavox.voxelize.cuda.rays import CudaRays
    from igavox.voxelize.rays.cpu import CpuRays

    def methods(cls):
        return {n: list(inspect.signature(f).parameters) for n, f in vars(cls).items()
                if callable(f) and not n.startswith("_")}
    assert methods(CpuRays) == methods(CudaRays)
    assert {"extract", "folds", "allocate", "run"} <= set(methods(CpuRays))
