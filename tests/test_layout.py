"""The package's structure, read from its source: no import circle between files or between
folders (lazy imports inside functions included), the costs and solvers independent of where
ticks come from, and the documented layout equal to the tree."""

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "jaxpush"
TOP = "<top>"  # the package's top-level modules: the data types every folder uses


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}
PACKAGES = {m for m, p in MODULES.items() if p.name == "__init__.py"}


def imported_modules(name: str, source: str, modules=None) -> set[str]:
    """The package's modules that ``source`` (the text of module ``name``) imports anywhere in
    it, inside functions too; ``from a import b`` is module ``a.b`` when that is a module."""
    modules = MODULES if modules is None else modules
    package = name if name in PACKAGES or f"{name}.__init__" in modules else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(parts + ([node.module] if node.module else []))
            found |= {f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names}
    result = set()
    for m in found:
        while m and m not in modules:
            m = m.rpartition(".")[0]
        if m and m != name:
            result.add(m)
    return result


IMPORTS = {m: imported_modules(m, p.read_text()) for m, p in MODULES.items()}


def folder(module: str) -> str:
    """The folder of ``module`` under ``jaxpush/`` (``sim``, ``io``, ...), or TOP."""
    parts = module.split(".")
    return parts[1] if len(parts) > 2 or module in PACKAGES - {"jaxpush"} else TOP


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one node (Tarjan's algorithm)."""
    index, low, stack, on_stack, found = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def file_graph(imports: dict[str, set[str]], packages: set[str]) -> dict[str, set[str]]:
    """Imports between files; an import of a package's ``__init__`` (its public namespace, which
    re-exports its modules) is not an edge."""
    return {m: {d for d in deps if d not in packages} for m, deps in imports.items()}


def folder_graph(imports: dict[str, set[str]]) -> dict[str, set[str]]:
    """Folder A -> folder B when a module of A imports one of B, directly or through top-level
    modules (so a detour through a top-level file does not hide a circle)."""
    graph: dict[str, set[str]] = {}
    for m, deps in imports.items():
        a = folder(m)
        if a == TOP:
            continue
        seen, todo = set(), list(deps)
        while todo:
            d = todo.pop()
            if d in seen:
                continue
            seen.add(d)
            b = folder(d)
            if b == TOP and d != "jaxpush":
                todo.extend(imports.get(d, ()))
            elif b not in (TOP, a):
                graph.setdefault(a, set()).add(b)
    return graph


def test_the_import_reader_sees_every_form_of_import():
    modules = {"jaxpush": 1, "jaxpush.sim": 1, "jaxpush.sim.physics": 1, "jaxpush.io": 1, "jaxpush.io.mcap": 1,
               "jaxpush.geometry": 1}
    source = ("import jaxpush.geometry\nfrom . import physics\nfrom ..io import mcap\n"
              "def f():\n    from jaxpush.io.mcap import read\n    import jaxpush\n")
    assert imported_modules("jaxpush.sim.procedures", source, modules) == {
        "jaxpush.geometry", "jaxpush.sim.physics", "jaxpush.io.mcap", "jaxpush"}


def test_circle_finder_finds_a_circle_and_a_clean_graph_has_none():
    assert circles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert circles({"a": {"b"}, "b": {"c"}, "c": set()}) == []
    # a circle between folders through a top-level module is still a circle
    imports = {"jaxpush.sim.x": {"jaxpush.helper"}, "jaxpush.helper": {"jaxpush.io.y"}, "jaxpush.io.y": {"jaxpush.sim.x"}}
    assert circles(folder_graph(imports)) == [["io", "sim"]]


def test_no_import_circle_between_files():
    assert len(MODULES) > 60
    assert circles(file_graph(IMPORTS, PACKAGES)) == []


def test_no_import_circle_between_folders():
    graph = folder_graph(IMPORTS)
    assert {"sim", "io", "solvers", "costs", "live", "cli"} <= set(graph) | {"costs"}
    assert circles(graph) == []


@pytest.mark.parametrize("layer", ["costs", "solvers"])
def test_costs_and_solvers_do_not_know_where_ticks_come_from(layer):
    forbidden = ("sim", "io", "calibration", "vision", "live", "cli", "evaluation", "peers")
    files = [m for m in MODULES if m.startswith(f"jaxpush.{layer}.") or m == f"jaxpush.{layer}"]
    assert len(files) >= 6
    bad = {m: sorted(d for d in IMPORTS[m] if d.split(".")[1] in forbidden) for m in files}
    assert not {m: d for m, d in bad.items() if d}


def test_sim_does_not_import_io():
    assert "io" not in folder_graph(IMPORTS).get("sim", set())


def _layout_names(text: str) -> set[str]:
    """The ``name/`` and ``name.py`` entries of a layout block."""
    return set(re.findall(r"(?m)^\s{2}(\w+/|\w+\.py)\s", text))


def _tree_names() -> set[str]:
    return ({p.name + "/" for p in PACKAGE.iterdir() if (p / "__init__.py").exists()}
            | {p.name for p in PACKAGE.glob("*.py") if p.name != "__init__.py"})


def test_the_design_layout_lists_the_tree():
    text = (ROOT / "docs" / "design.md").read_text()
    section = text[text.index("## 11. Layout of the code"):]
    block = section[section.index("```") + 3:]
    block = block[:block.index("```")]
    assert _layout_names(block) == _tree_names()


def test_the_readme_map_lists_the_tree():
    text = (ROOT / "README.md").read_text()
    section = text[text.index("## Layout"):]
    block = section[section.index("```") + 3:]
    block = block[:block.index("```")]
    assert _layout_names(block) == _tree_names()


def private_reaches(name: str, source: str, modules=None) -> list[str]:
    """Private names (``_x``) of modules in other folders that ``source`` (module ``name``)
    imports or reads through a module alias: ``from jaxpush.a import _f``,
    ``import jaxpush.a as A; A._f``. A folder's private names are its own modules' to share
    (``costs/factors.py`` evaluates each cost's private fused form), and private modules
    (``jaxpush._json``, ``jaxpush.cli._common``) are the package's own."""
    modules = MODULES if modules is None else modules
    tree, found, aliases = ast.parse(source), [], {}
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("jaxpush"):
            for a in node.names:
                full = f"{node.module}.{a.name}"
                if full in modules:
                    aliases[a.asname or a.name] = full
                elif a.name.startswith("_") and not _same_folder(node.module, name):
                    found.append(f"{node.module}.{a.name}")
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name in modules and a.asname:
                    aliases[a.asname] = a.name
    for node in ast.walk(tree):
        if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in aliases
                and node.attr.startswith("_") and not node.attr.startswith("__")
                and f"{aliases[node.value.id]}.{node.attr}" not in modules
                and not _same_folder(aliases[node.value.id], name)):
            found.append(f"{aliases[node.value.id]}.{node.attr}")
    return found


def _same_folder(a: str, b: str) -> bool:
    return a.rpartition(".")[0] == b.rpartition(".")[0]


def test_the_private_name_reader_finds_both_forms():
    modules = {"jaxpush.io.schemas": 1, "jaxpush.solvers.window": 1, "jaxpush.cli._common": 1, "jaxpush.cli": 1}
    source = ("from jaxpush.io import schemas as S\nfrom jaxpush.solvers.window import _last, step\n"
              "from jaxpush.cli import _common\nx = S._object(1) + S.public + _common.Parser")
    assert private_reaches("jaxpush.live.recording", source, modules) == [
        "jaxpush.solvers.window._last", "jaxpush.io.schemas._object"]
    assert private_reaches("jaxpush.solvers.batch", "from jaxpush.solvers.ekf import _ekf", modules) == []


def test_no_module_reaches_into_another_modules_private_names():
    bad = {m: private_reaches(m, p.read_text()) for m, p in MODULES.items()}
    assert not {m: names for m, names in bad.items() if names}
