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
        "shipped",
        "lazy",
        "timing",
    },
    {"filtering", "world", "io"},
    {"data", "localization", "viz"},
    # Training selects its checkpoints by the paper's protocol: evaluation lies below it.
    {"evaluate"},
    {"training"},
    {"robot", "export"},
    {"bench", "demo", "experiments"},
    {"cli", "cli_base", "cli_flags", "cli_robot"},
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


# ------------------------------------------------------------------ import cycles


def _import_graph() -> dict[str, set[str]]:
    """Module -> the pfnets modules it imports (lazy imports included). ``from pkg import
    name`` imports the submodule ``pkg.name`` when there is one, else ``pkg`` itself."""
    modules = {name for _, name in _modules()}
    graph: dict[str, set[str]] = {}
    for path, name in _modules():
        targets = set()
        for module, _, names in _imports(ast.parse(path.read_text())):
            subs = {f"{module}.{n}" for n in names} & modules
            targets |= subs if subs else {module}
            if subs != {f"{module}.{n}" for n in names}:
                targets.add(module)  # some names are not submodules: the package itself
        graph[name] = {t for t in targets if t in modules and t != name}
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The import cycles of ``graph``: its strongly connected components of two or more
    modules (Tarjan's algorithm, iterative), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph.get(child, ())))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1:
                    found.append(sorted(component))
    return found


def test_no_import_cycles():
    cycles = _cycles(_import_graph())
    assert not cycles, "import cycles (lazy imports count):\n" + "\n".join(map(str, cycles))


def test_the_cycle_check_sees_a_cycle():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": {"e"}}
    assert _cycles(graph) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


# ------------------------------------------------------- localization's two floors

#: The kinds' modules (the top floor): each imports only the shared floor below it.
KIND_MODULES = {
    "pfnets.localization.pfnet",
    "pfnets.localization.pfnet_fast",
    "pfnets.localization.floorplan_depth",
    "pfnets.localization.odometry",
    "pfnets.localization.lstm_net",
    "pfnets.localization.hf_net",
    "pfnets.localization.classical",
    "pfnets.localization.classical.models",
}


def test_kinds_import_only_the_shared_floor():
    graph = _import_graph()
    bad = []
    package = "pfnets.localization.classical"  # a kind's package: its modules are its own
    for module in sorted(KIND_MODULES):
        for target in graph[module]:
            foreign = target in KIND_MODULES or target.startswith(package + ".")
            if foreign and not (module.startswith(package) and target.startswith(package)):
                bad.append(f"{module} imports {target}, a module of another kind")
        if "pfnets.localization" in graph[module]:
            bad.append(f"{module} imports the package door pfnets.localization (every kind)")
    assert not bad, "\n".join(bad)


def test_every_registered_kind_lives_in_a_kind_module():
    import pfnets.localization as loc

    # Kinds a user (or a test, or a docs example) registers live elsewhere: the package's own.
    homes = {loc.model_class(kind).__module__ for kind in loc.model_kinds()}
    ours = {home for home in homes if home.startswith("pfnets.")}
    assert ours <= KIND_MODULES, ours - KIND_MODULES
    expected = {"pfnet", "pfnet-fast", "floorplan-depth", "beam", "likelihood-field", "odometry-nf",
                "hf-net"}  # fmt: skip
    assert expected <= set(loc.model_kinds())
