"""The package's layering, read from its imports: no lower layer imports a higher one,
and no module reaches into another module's private names.

The layers (``docs/design.md``), lowest first; a module may import its own layer and
any lower one. Imports inside functions count the same as top-level ones: a lazy
import is still a dependency.
"""

from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "pfnets"

#: Top-level units of ``pfnets`` (a subpackage or a module) by layer.
LAYERS: list[set[str]] = [
    {
        "pfnets",
        "errors",
        "atomic",
        "config",
        "runtime",
        "geometry",
        "metrics",
        "sampling",
        "raycast",
        "timing",
    },
    {"filtering", "world", "io"},
    {"data", "localization", "viz"},
    {"training", "evaluate"},
    {"robot", "export"},
    {"bench", "demo"},
    {"cli"},
]
LAYER_OF = {unit: i for i, units in enumerate(LAYERS) for unit in units}

#: Private-looking attributes that belong to third-party objects (torch's tensor
#: version counter), not to another pfnets module.
FOREIGN_PRIVATE = {"_version"}


def _unit(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "pfnets"


def _modules() -> list[tuple[Path, str]]:
    out = []
    for path in sorted(SRC.rglob("*.py")):
        rel = path.relative_to(SRC.parent).with_suffix("")
        name = ".".join(rel.parts).removesuffix(".__init__")
        out.append((path, name))
    return out


def _imports(tree: ast.AST) -> list[tuple[str, int, list[str]]]:
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("pfnets"):
            found.append((node.module, node.lineno, [a.name for a in node.names]))
        elif isinstance(node, ast.Import):
            found += [(a.name, node.lineno, []) for a in node.names if a.name.startswith("pfnets")]
    return found


def test_every_unit_has_a_layer():
    units = {_unit(name) for _, name in _modules()}
    assert units <= set(LAYER_OF), f"units without a layer: {sorted(units - set(LAYER_OF))}"


def test_no_lower_layer_imports_a_higher_one():
    bad = []
    for path, name in _modules():
        me = LAYER_OF[_unit(name)]
        for module, line, _ in _imports(ast.parse(path.read_text())):
            if LAYER_OF.get(_unit(module), -1) > me:
                bad.append(f"{path.relative_to(SRC)}:{line} imports {module}")
    assert not bad, "imports reaching up a layer:\n" + "\n".join(bad)


def test_no_private_names_across_modules():
    bad = []
    for path, name in _modules():
        tree = ast.parse(path.read_text())
        for module, line, names in _imports(tree):
            if module != name:
                bad += [f"{path.relative_to(SRC)}:{line} imports {n}" for n in names if n[0] == "_"]
        for node in ast.walk(tree):
            if (
                isinstance(node, ast.Attribute)
                and node.attr.startswith("_")
                and not node.attr.startswith("__")
                and node.attr not in FOREIGN_PRIVATE
                and not (isinstance(node.value, ast.Name) and node.value.id in ("self", "cls"))
            ):
                bad.append(f"{path.relative_to(SRC)}:{node.lineno} uses {ast.unparse(node)}")
    assert not bad, "private names used outside their module:\n" + "\n".join(bad)


def test_the_checks_see_a_violation(tmp_path):
    """The import reader finds lazy imports and private names (so the tests above can fail)."""
    tree = ast.parse(
        "def f():\n    from pfnets.cli import main\n    from pfnets.world.furniture import _x\n"
    )
    found = _imports(tree)
    assert [m for m, _, _ in found] == ["pfnets.cli", "pfnets.world.furniture"]
    assert LAYER_OF[_unit(found[0][0])] > LAYER_OF["io"]
    assert found[1][2] == ["_x"]
