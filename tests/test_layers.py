"""The import graph holds the layers of docs/architecture.md: every import (lazy ones inside functions too)
points to a lower layer, never up or sideways, except the one sideways edge named below.

    cli -> pipelines / training / evaluation -> models / data / metrics -> io -> geometry -> utils -> errors

Parsed with ``ast`` (nothing is imported), so a new upward import fails here with its file and line.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src" / "amb3r"

LAYERS: list[set[str]] = [
    {"errors", "__init__"},
    {"utils"},
    {"geometry"},
    {"io"},  # file formats use geometry's rotation conversions (COLMAP and TUM store quaternions)
    {"models", "data", "metrics"},
    {"pipelines", "training", "evaluation"},
    {"cli"},
]
# the benchmarks run the recipes: evaluation may call pipelines (never the other way)
SIDEWAYS = {("evaluation", "pipelines")}
# inside pipelines: the shared pieces and the base-model adapter know no recipe; SfM and VO know each
# other only through them (reconstruct dispatches to the VO / SfM recipes)
PIPELINE_RULES = {
    "common": set(),
    "base_model": {"common"},
    "vo": {"common", "base_model"},
    "sfm": {"common", "base_model"},
    "reconstruct": {"common", "base_model", "vo", "sfm"},
}


def _layer(package: str) -> int:
    for i, names in enumerate(LAYERS):
        if package in names:
            return i
    raise AssertionError(f"amb3r.{package} is in no layer of tests/test_layers.py: add it")


def _imports(path: Path, package_root: str) -> Iterator[tuple[int, str]]:
    """``(line, module)`` of every absolute or relative import of ``package_root`` in ``path``."""
    tree = ast.parse(path.read_text(), filename=str(path))
    here = path.relative_to(ROOT / ("src" if package_root == "amb3r" else ".")).with_suffix("").parts
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] == package_root:
                    yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against this module's package
                base = list(here[: len(here) - node.level])
                module = ".".join(base + ([node.module] if node.module else []))
                if not node.module:
                    for alias in node.names:
                        yield node.lineno, f"{module}.{alias.name}"
                    continue
            else:
                module = node.module or ""
            if module.split(".")[0] == package_root:
                yield node.lineno, module


def _modules(root: Path) -> list[Path]:
    return sorted(p for p in root.rglob("*.py") if "__pycache__" not in p.parts)


def test_src_imports_point_down_the_layers() -> None:
    bad = []
    for path in _modules(SRC):
        rel = path.relative_to(SRC)
        own = rel.parts[0].removesuffix(".py")
        for line, module in _imports(path, "amb3r"):
            parts = module.split(".")
            target = parts[1] if len(parts) > 1 else "__init__"
            if target == own:
                continue
            if (own, target) in SIDEWAYS or _layer(target) < _layer(own):
                continue
            bad.append(f"src/amb3r/{rel}:{line} imports {module} ({own} -> {target})")
    assert not bad, "upward or sideways imports:\n" + "\n".join(bad)


def test_pipeline_recipes_share_only_through_common() -> None:
    bad = []
    for path in _modules(SRC / "pipelines"):
        rel = path.relative_to(SRC / "pipelines")
        own = rel.parts[0].removesuffix(".py")
        if own == "__init__":
            continue
        for line, module in _imports(path, "amb3r"):
            parts = module.split(".")
            if parts[:2] != ["amb3r", "pipelines"] or len(parts) < 3 or parts[2] == own:
                continue
            if parts[2] not in PIPELINE_RULES[own]:
                bad.append(f"src/amb3r/pipelines/{rel}:{line} imports {module}")
    assert not bad, "pipelines imports outside the rules:\n" + "\n".join(bad)


@pytest.mark.parametrize("folder", ["data_prep", "benchmarks"])
def test_no_import_cycles_between_modules(folder: str) -> None:
    graph: dict[str, set[str]] = {}
    for path in _modules(ROOT / folder):
        name = ".".join(path.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")
        graph[name] = {m for _, m in _imports(path, folder)}
    for name in graph:  # resolve "from .x import y" to a module where y is one
        graph[name] = {m if m in graph else m.rsplit(".", 1)[0] for m in graph[name]} - {name}
    cycles = []
    for a, targets in graph.items():
        for b in targets:
            if a in graph.get(b, set()) and a < b and not (a.startswith(b + ".") or b.startswith(a + ".")):
                cycles.append(f"{a} <-> {b}")
    assert not cycles, "modules that import each other:\n" + "\n".join(cycles)
