"""The package's shape, read from its source: the layer order of the imports (no import from a
lower layer to a higher one, none between the packages of one layer), no import cycle, bpy only in
texpose/render/blender/, and no function in texpose/pipeline/ longer than 60 lines."""
from __future__ import annotations

import ast
from pathlib import Path

import networkx as nx
import pytest

PKG = Path(__file__).resolve().parents[1] / "texpose"
# data flows up this list: a module may import its own package and lower layers only, so that the
# lower layers (geometry, data) stay usable without torch or Blender and no import cycle can form
LAYERS = [("geometry",), ("data",), ("runinfo", "config", "checkpoint"), ("render", "eval", "report"), ("texture", "pose"), ("bake",),
          ("pipeline",), ("cli", "api")]
RANK = {part: i for i, layer in enumerate(LAYERS) for part in layer}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(PKG.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports(path: Path) -> list[tuple[str, int]]:
    """Every texpose module ``path`` imports, at module level or inside functions, with its line."""
    mod = module_name(path)
    pkg = mod if path.name == "__init__.py" else mod.rsplit(".", 1)[0]
    out = []
    for n in ast.walk(ast.parse(path.read_text())):
        if isinstance(n, ast.ImportFrom):
            base = pkg.split(".")[: len(pkg.split(".")) - (n.level - 1)] if n.level else []
            target = ".".join(base + ([n.module] if n.module else []))
            names = [f"{target}.{a.name}" for a in n.names]
            out += [(t, n.lineno) for t in [target] + names if t.startswith("texpose")]
        elif isinstance(n, ast.Import):
            out += [(a.name, n.lineno) for a in n.names if a.name.startswith("texpose")]
    return out


def graph() -> nx.DiGraph:
    mods = {module_name(p): p for p in PKG.rglob("*.py")}
    g = nx.DiGraph()
    g.add_nodes_from(mods)
    for m, p in mods.items():
        for t, line in imports(p):
            if t in mods and t != m:
                g.add_edge(m, t, line=line)
    return g


def area(mod: str) -> str:
    return mod.split(".")[1] if "." in mod else "texpose"


def test_every_module_has_a_layer():
    unknown = sorted({area(m) for m in graph() if area(m) not in RANK and m != "texpose"})
    assert not unknown, f"add these to LAYERS: {unknown}"


def wrong_arrows(g: nx.DiGraph) -> list[str]:
    """Imports from a layer to a higher one, or to another package of the same layer."""
    bad = []
    for a, b, data in g.edges(data=True):
        if "texpose" in (a, b) or area(a) == area(b):
            continue
        if RANK[area(b)] >= RANK[area(a)]:
            bad.append(f"{a}:{data.get('line')} imports {b} ({area(a)} is layer {RANK[area(a)]}, "
                       f"{area(b)} layer {RANK[area(b)]})")
    return bad


def cycles(g: nx.DiGraph) -> list[list[str]]:
    """Import cycles between modules (package __init__ re-exports left aside)."""
    g = g.copy()
    g.remove_nodes_from([m for m in list(g) if m.count(".") == 1 and (PKG / m.split(".")[1]).is_dir()])
    return list(nx.simple_cycles(g))


def test_no_import_runs_back_up_or_sideways():
    bad = wrong_arrows(graph())
    assert not bad, "\n".join(bad)


def test_no_import_cycle():
    found = cycles(graph())
    assert not found, found[:5]


def test_bpy_only_in_render_blender():
    users = [module_name(p) for p in PKG.rglob("*.py")
             if any(isinstance(n, (ast.Import, ast.ImportFrom)) and
                    ((isinstance(n, ast.Import) and any(a.name.split(".")[0] == "bpy" for a in n.names)) or
                     (isinstance(n, ast.ImportFrom) and not n.level and (n.module or "").split(".")[0] == "bpy"))
                    for n in ast.walk(ast.parse(p.read_text())))]
    assert users and all(u.startswith("texpose.render.blender") for u in users), users


@pytest.mark.parametrize("path", sorted((PKG / "pipeline").glob("*.py")), ids=lambda p: p.name)
def test_pipeline_functions_are_short(path):
    long = [f"{path.name}:{n.lineno} {n.name}: {n.end_lineno - n.lineno + 1} lines"
            for n in ast.walk(ast.parse(path.read_text()))
            if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef)) and n.end_lineno - n.lineno + 1 > 60]
    assert not long, long


def test_the_checks_see_what_they_forbid():
    """Not vacuous: the real graph has the edges it checks, and an arrow back up (data -> eval, the
    one parse_id_list made), a sideways one (pose -> texture) and a cycle are reported."""
    g = graph()
    assert g.has_edge("texpose.pipeline.loop", "texpose.pipeline.stages")
    assert g.has_edge("texpose.pose.objects", "texpose.geometry.symmetry")
    bad = g.copy()
    bad.add_edge("texpose.data.cli", "texpose.eval.cli")
    bad.add_edge("texpose.pose.objects", "texpose.texture.field")
    bad.add_edge("texpose.geometry.camera", "texpose.geometry.raycast")
    bad.add_edge("texpose.geometry.raycast", "texpose.geometry.camera")
    assert len(wrong_arrows(bad)) == 2
    assert any(set(c) == {"texpose.geometry.camera", "texpose.geometry.raycast"} for c in cycles(bad))
