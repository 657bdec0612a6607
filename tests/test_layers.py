"""The host package's layers (docs/ARCHITECTURE.md): no import runs upward, sub-packages import each other without cycles, no source file is more than about 600 lines."""
from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "host" / "seagr"
MAX_LINES = 640  # "about 600": the largest (the registry's presets and column mapping) is near it
# Lowest first: a module may import its own layer and those below, never one above.
LAYERS = [
    ("seagr", "seagr._protocol", "seagr.errors", "seagr.paths"),
    ("seagr.board", "seagr.greeting", "seagr.records", "seagr.perception", "seagr.speech", "seagr.sim",
     "seagr.listening"),
    ("seagr.session",),
    ("seagr.console", "seagr.venue"),
    ("seagr.commands",),
    ("seagr.cli",),
]


def module_name(path: Path) -> str:
    """seagr.a.b for host/seagr/a/b.py (a package's __init__ is the package)."""
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def unit_of(module: str) -> str:
    """The layer entry a module belongs to: the longest listed prefix."""
    names = [n for layer in LAYERS for n in layer if module == n or module.startswith(n + ".")]
    return max(names, key=len)


def layer_of(module: str) -> int:
    """The layer of a module."""
    unit = unit_of(module)
    return next(i for i, layer in enumerate(LAYERS) if unit in layer)


def imports_of(path: Path) -> list[tuple[int, str]]:
    """(line, absolute module) of every seagr import in a source file, also those inside functions."""
    module = module_name(path)
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.startswith("seagr"):
                for alias in node.names:  # "from . import ports" imports the submodule
                    sub = f"{target}.{alias.name}"
                    is_module = (PACKAGE.parent / (sub.replace(".", "/") + ".py")).exists() or \
                        (PACKAGE.parent / sub.replace(".", "/")).is_dir()
                    out.append((node.lineno, sub if is_module else target))
        elif isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names if a.name.startswith("seagr")]
    return out


def sources() -> list[Path]:
    """Every Python source of the package."""
    return sorted(p for p in PACKAGE.rglob("*.py") if "__pycache__" not in p.parts)


def test_no_import_runs_upward():
    upward = []
    for path in sources():
        here = module_name(path)
        for line, target in imports_of(path):
            if layer_of(target) > layer_of(here):
                upward.append(f"{path.relative_to(PACKAGE.parent)}:{line}: {here} (layer {layer_of(here)}) imports "
                              f"{target} (layer {layer_of(target)})")
    assert not upward, "\n".join(upward)


def test_sub_packages_import_each_other_without_cycles():
    edges: dict[str, set[str]] = {}
    for path in sources():
        here = unit_of(module_name(path))
        for _, target in imports_of(path):
            there = unit_of(target)
            if there != here and layer_of(there) == layer_of(here):
                edges.setdefault(here, set()).add(there)

    def reaches(start: str, goal: str, seen: set[str]) -> bool:
        """Whether goal is reachable from start."""
        return any(n == goal or (n not in seen and reaches(n, goal, seen | {n})) for n in edges.get(start, ()))
    cycles = sorted(f"{a} <-> {b}" for a in edges for b in edges[a] if reaches(b, a, {b}))
    assert not cycles, cycles


def test_no_source_file_is_longer_than_about_600_lines():
    long = {str(p.relative_to(PACKAGE.parent)): n for p in sources()
            if (n := len(p.read_text(encoding="utf-8").splitlines())) > MAX_LINES}
    assert not long, long


def test_the_layers_cover_every_module():
    for path in sources():
        assert unit_of(module_name(path)), path
