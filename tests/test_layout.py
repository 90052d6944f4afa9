"""The package's import graph: no loop between its parts, and nothing imports upwards.

The parts are the top-level modules and sub-packages of ``mponav``; :data:`LAYERS` lists
them from the bottom up, as the README's layout paragraph does.  Every import (at module
level or inside a function) of one part by another must go to a lower layer.
"""

import ast
from collections import defaultdict
from pathlib import Path

import mponav

SRC = Path(mponav.__file__).resolve().parent

#: bottom → top; a part may import only parts of lower layers
LAYERS = (
    {"errors", "_version", "_jit_cache", "rotation"},
    {"log", "earth", "kinematics"},
    {"models", "calibration", "mpo", "io", "sim"},
    {"estimators"},
    {"profiles"},
    {"evaluation", "streaming"},
    {"plots"},
    {"cli"},
    {"__main__"},
)


def _part(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def import_graph() -> dict:
    """``{part: {part it imports: [files]}}`` over every file of the package."""
    edges = defaultdict(lambda: defaultdict(list))
    for f in SRC.rglob("*.py"):
        rel = f.relative_to(SRC.parent).with_suffix("")
        mod = ".".join(rel.parts[:-1] if rel.name == "__init__" else rel.parts)
        src = _part(mod)
        if not src:
            continue  # the package's own __init__ (version, errors, the jit cache set-up)
        for node in ast.walk(ast.parse(f.read_text(encoding="utf-8"))):
            names = []
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                if node.module == "mponav":
                    names = [f"mponav.{a.name}" for a in node.names]
                elif node.module.startswith("mponav."):
                    names = [node.module]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names if a.name.startswith("mponav.")]
            for n in names:
                if _part(n) != src:
                    edges[src][_part(n)].append(str(f.relative_to(SRC)))
    return edges


def test_every_part_has_a_layer():
    parts = {p.stem if p.is_file() else p.name for p in SRC.iterdir()
             if (p.suffix == ".py" and p.stem != "__init__") or (p / "__init__.py").is_file()}
    placed = set().union(*LAYERS)
    assert parts == placed, (parts - placed, placed - parts)


def not_downwards(graph) -> list[str]:
    """The imports of ``graph`` (:func:`import_graph`) that do not go to a lower layer."""
    layer = {p: i for i, layer_parts in enumerate(LAYERS) for p in layer_parts}
    return [f"{src} -> {dst} ({', '.join(sorted(set(files)))})"
            for src, dsts in graph.items() for dst, files in dsts.items()
            if layer[dst] >= layer[src]]


def test_nothing_imports_upwards_or_sideways():
    graph = import_graph()
    assert graph["estimators"]["models"] and graph["cli"]["estimators"]  # the walk sees imports
    assert not not_downwards(graph)


def test_the_check_finds_a_loop_and_a_sideways_import():
    # the loop this layout removed: models/ins.py -> ins/strapdown.py -> models/ahrs.py
    assert not_downwards({"models": {"estimators": ["models/ins.py"]},
                          "estimators": {"models": ["estimators/ekf.py"]}}) == [
        "models -> estimators (models/ins.py)"]
    assert len(not_downwards({"io": {"sim": ["io/x.py"]}})) == 1
