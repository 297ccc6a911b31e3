"""The layer rule of docs/architecture.md, checked on the code itself.

Every import of a project module — at module level or inside a function, absolute or relative — is
read with ``ast`` and must go to the importer's own layer or a layer below; the independent nodes of
Fig. 1 (control, plant, network) do not import each other, nor do the user-facing groups (studies,
hil, sweep); ``channel/`` imports nothing of ``cosim``; the import graph has no cycle; and docs/architecture.md
names exactly the modules that exist.
"""
from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "architecture.md"

#: package or module → layer; a module belongs to the longest prefix that names it.
LAYERS: dict[str, int] = {
    "channel": 0,
    "cosim.model": 1, "cosim.cbuild": 1, "cosim.children": 1, "cosim.atomic": 1, "cosim.blas": 1,
    "cosim.control": 2, "cosim.plant": 2, "cosim.network": 2,
    "cosim.config": 3, "cosim.config_values": 3, "cosim.assemble": 3, "cosim.loop": 3, "cosim.fleet": 3, "cosim.results": 3, "cosim.verdict": 3, "cosim.exits": 3, "cosim.open_loop_cache": 3,
    "cosim.record": 3,
    "cosim.studies": 4, "cosim.hil": 4, "cosim.sweep": 4,
    "cosim.cli": 5,
    "cosim": 6, "cosim.__main__": 6,        # the package face (resolve, run) and ``python -m cosim``
    "cosim.entry": 6,                       # the ``cosim`` command's entry point
}
#: layers whose packages are siblings: a module there imports only its own package (and lower layers)
SIBLING_LAYERS = {2, 4}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def project_modules() -> dict[str, Path]:
    files = [*ROOT.glob("cosim/**/*.py"), *ROOT.glob("channel/**/*.py")]
    return {module_name(p): p for p in sorted(files) if "__pycache__" not in p.parts}


def imports_of(name: str, path: Path, known: set[str]) -> set[str]:
    """Project modules that ``name`` imports anywhere in its file."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)]
                stem = ".".join(base + ([node.module] if node.module else []))
            else:
                stem = node.module or ""
            # ``from pkg import sub`` imports the submodule ``pkg.sub`` when there is one
            targets = [f"{stem}.{a.name}" if f"{stem}.{a.name}" in known else stem for a in node.names]
        else:
            continue
        for t in targets:
            while t and t not in known:          # ``import cosim.model.basis.x`` → the module it names
                t = t.rpartition(".")[0]
            if t and t != name:
                found.add(t)
    return found


def import_graph() -> dict[str, set[str]]:
    mods = project_modules()
    return {name: imports_of(name, path, set(mods)) for name, path in mods.items()}


def layer_of(module: str) -> tuple[int, str]:
    """(layer, the package or module that places it there)."""
    best = max((p for p in LAYERS if module == p or module.startswith(p + ".")), key=len, default=None)
    if best is None:
        raise KeyError(module)
    return LAYERS[best], best


def violations(graph: dict[str, set[str]]) -> list[str]:
    out = []
    for src, targets in sorted(graph.items()):
        ls, ps = layer_of(src)
        for dst in sorted(targets):
            ld, pd = layer_of(dst)
            if ld > ls:
                out.append(f"{src} (layer {ls}) imports {dst} (layer {ld}): imports go down only")
            elif ld == ls and ls in SIBLING_LAYERS and ps != pd:
                out.append(f"{src} imports its sibling {dst}: {ps} and {pd} are independent")
            if ps == "channel" and not pd == "channel":
                out.append(f"{src} imports {dst}: channel/ stays free of cosim")
    return out


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle per strongly connected component of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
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
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def has_code(path: Path) -> bool:
    """More than a docstring (a package whose ``__init__`` only describes it is not a module of its own)."""
    body = ast.parse(path.read_text()).body
    return any(not (isinstance(n, ast.Expr) and isinstance(n.value, ast.Constant)) for n in body)


def test_every_module_has_a_layer():
    unplaced = []
    for m in project_modules():
        try:
            layer_of(m)
        except KeyError:
            unplaced.append(m)
    assert not unplaced, f"modules outside every layer (add them to LAYERS and docs/architecture.md): {unplaced}"


def test_imports_only_go_down():
    assert violations(import_graph()) == []


def test_no_import_cycle():
    assert cycles(import_graph()) == []


def test_the_walker_sees_lazy_and_relative_imports():
    """The checks above only mean something if the graph holds the imports: a function-level import
    (assemble → plant.fmu), ``from . import sub`` (controller → native) and absolute ones (__main__)."""
    g = import_graph()
    assert "cosim.plant.fmu" in g["cosim.assemble"]
    assert "cosim.control.native" in g["cosim.control.controller"]
    assert "cosim.entry" in g["cosim.__main__"] and "cosim.cli" in g["cosim.entry"]
    assert {"cosim.channel", "channel"} & set(g) == {"channel"}   # channel/ is one package at the bottom
    assert "channel.codec" in g["cosim.network.channel"]
    # relative imports one package deeper: the studies' sub-packages (stability/, reproduce/)
    assert "cosim.studies.summary_csv" in g["cosim.studies.stability.map"]          # from .. import summary_csv
    assert "cosim.studies.stability.l2" in g["cosim.studies.reproduce.claims"]      # from ..stability.l2 import
    assert "cosim.config" in g["cosim.studies.stability.l2"]                        # from ...config import


@pytest.mark.parametrize("edge, message", [
    (("cosim.model.basis", "cosim.loop"), "imports go down only"),
    (("cosim.control.controller", "cosim.plant.fmu"), "independent"),
    (("cosim.studies.figures", "cosim.hil.nodes"), "independent"),
    (("cosim.studies.stability.map", "cosim.sweep.runner"), "independent"),   # a study's sub-package is a study
    (("cosim.studies.reproduce.claims", "cosim.cli.args"), "imports go down only"),
    (("channel.codec", "cosim.model.basis"), "free of cosim"),
])
def test_the_rule_rejects_a_wrong_import(edge, message):
    src, dst = edge
    assert any(message in v for v in violations({src: {dst}}))


def test_a_cycle_is_found():
    g = {"cosim.loop": {"cosim.results"}, "cosim.results": {"cosim.record.files"},
         "cosim.record.files": {"cosim.loop"}, "cosim.config": set()}
    assert cycles(g) == [["cosim.loop", "cosim.record.files", "cosim.results"]]


def test_architecture_doc_names_exactly_the_modules():
    """docs/architecture.md lists every module as a path (``cosim/plant/fmu.py``); none missing, none stale."""
    named = set(re.findall(r"`((?:cosim|channel)/[\w/]+\.py)`", DOC.read_text()))
    real = {str(p.relative_to(ROOT)) for p in project_modules().values()
            if (p.name != "__init__.py" or has_code(p)) and p.parent != ROOT / "channel" / "dialect"}
    assert sorted(real - named) == [], "modules missing from docs/architecture.md"
    assert sorted(named - real) == [], "docs/architecture.md names modules that do not exist"
