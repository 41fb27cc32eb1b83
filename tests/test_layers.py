"""The package's layers hold: no module imports from a layer above its own, no module-level
import cycle, and README's tree shows the layers in the order this test checks."""

from __future__ import annotations

import ast
import re
import shutil
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: The layers of dldsctl, bottom to top: a module imports only from its own layer and those
#: before it. README's tree of the package lists them in this order.
LAYERS = [
    "errors",
    "files",
    "toolchain",
    "maths",
    "env",
    "lfd",
    "training",
    "storage",
    "runs",
    "figures",
    "api",
    "cli",
    "__main__",
]


def module_name(package: Path, path: Path) -> str:
    parts = path.relative_to(package.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports(package: Path) -> list[tuple[str, str, int, bool]]:
    """Every import of a dldsctl module in ``package``: (importer, imported, line, whether it
    runs: at module level or inside a function, but not under ``if TYPE_CHECKING``)."""
    found = []
    known = {module_name(package, p) for p in package.rglob("*.py")}
    for path in sorted(package.rglob("*.py")):
        importer = module_name(package, path)
        tree = ast.parse(path.read_text(), str(path))
        typing_only = {
            id(inner)
            for node in ast.walk(tree)
            if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test)
            for inner in ast.walk(node)
        }
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                # a module imported from its package is an import of that module
                inner = [f"{node.module}.{a.name}" for a in node.names]
                names = [n for n in inner if n in known] or [node.module]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            else:
                continue
            for name in names:
                if name == "dldsctl" or name.startswith("dldsctl."):
                    found.append((importer, name, node.lineno, id(node) not in typing_only))
    return found


def layer_of(module: str) -> int:
    parts = module.split(".")
    if len(parts) == 1:  # the package's face, dldsctl/__init__.py, re-exports the API
        return LAYERS.index("api")
    return LAYERS.index(parts[1])


def upward_imports(package: Path) -> list[str]:
    """'importer:line imports name' for each import from a higher layer."""
    return [
        f"{importer}:{line} imports {name}"
        for importer, name, line, _ in imports(package)
        if layer_of(name) > layer_of(importer)
    ]


def import_cycles(package: Path) -> list[list[str]]:
    """Cycles among the imports that run, at module level or inside a function (a cycle a
    function-level import closes is one all the same: the two modules need each other)."""
    graph: dict[str, set[str]] = {}
    known = {module_name(package, p) for p in package.rglob("*.py")}
    for importer, name, _, runs in imports(package):
        target = name if name in known else name.rsplit(".", 1)[0]
        if runs and target != importer and target in known:
            graph.setdefault(importer, set()).add(target)
    cycles, state = [], {}

    def visit(node: str, path: list[str]) -> None:
        state[node] = "open"
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == "open":
                cycles.append(path[path.index(nxt) :] + [nxt])
            elif nxt not in state:
                visit(nxt, [*path, nxt])
        state[node] = "closed"

    for node in sorted(graph):
        if node not in state:
            visit(node, [node])
    return cycles


def test_every_top_level_module_has_a_layer() -> None:
    package = ROOT / "dldsctl"
    names = {p.stem if p.is_file() else p.name for p in package.iterdir()}
    names = {n for n in names if not n.startswith((".", "_")) or n == "__main__"}
    names.discard("__pycache__")
    assert names <= set(LAYERS), sorted(names - set(LAYERS))


def test_no_module_imports_from_a_layer_above_its_own() -> None:
    assert upward_imports(ROOT / "dldsctl") == []


def test_no_import_cycle() -> None:
    assert import_cycles(ROOT / "dldsctl") == []


def test_the_checks_find_a_planted_upward_import_and_cycle(tmp_path: Path) -> None:
    package = tmp_path / "dldsctl"
    shutil.copytree(ROOT / "dldsctl", package, ignore=shutil.ignore_patterns("__pycache__"))
    lds = package / "maths" / "lds.py"
    lds.write_text("from dldsctl.storage.config import BASE_DEFAULTS\n" + lds.read_text())
    found = upward_imports(package)
    assert found == ["dldsctl.maths.lds:1 imports dldsctl.storage.config"]
    errors = package / "errors.py"
    errors.write_text("import dldsctl.files\n" + errors.read_text())
    assert ["dldsctl.errors", "dldsctl.files", "dldsctl.errors"] in import_cycles(package)


def test_a_function_level_import_that_closes_a_cycle_is_found(tmp_path: Path) -> None:
    """The cycle the store had (store.py imported integrity.py inside a function, integrity.py
    imported store.py at its top) is one: the check reads imports inside functions too, and
    from a package (``from dldsctl.storage import store``) as the module's."""
    package = tmp_path / "dldsctl"
    shutil.copytree(ROOT / "dldsctl", package, ignore=shutil.ignore_patterns("__pycache__"))
    integrity = package / "storage" / "integrity.py"
    text = integrity.read_text()
    integrity.write_text(text + "\n\ndef _state(d):\n    from dldsctl.storage import store\n\n"
                         "    return store.run_state(d)\n")  # fmt: skip
    pair = {"dldsctl.storage.integrity", "dldsctl.storage.store"}
    assert any(pair <= set(cycle) for cycle in import_cycles(package))


def test_the_architecture_page_lists_the_layers_in_their_order() -> None:
    """docs/architecture.md's table of layers, bottom to top, as the imports have them (the
    README points to it)."""
    text = (ROOT / "docs" / "architecture.md").read_text()
    table = text.split("## Layers", 1)[1].split("\n\n| layer |", 1)[1].split("\n\n", 1)[0]
    cells = [row.split("|")[1] for row in table.splitlines()[2:] if row.startswith("|")]
    listed = [a or b for cell in cells for a, b in re.findall(r"`(\w+)\.py`|`(\w+)/`", cell)]
    assert listed == [n for n in LAYERS if n != "__main__"], f"docs/architecture.md: {listed}"
    assert "docs/architecture.md" in (ROOT / "README.md").read_text()
