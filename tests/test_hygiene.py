"""Code hygiene of the package: no swallowed exceptions, no finalizers that hide errors.

A broad ``except`` whose body is only ``pass`` (or ``...``) hides every bug
behind it, a bare ``except:`` also catches KeyboardInterrupt and SystemExit,
and a ``__del__`` that catches broadly runs at unpredictable times and hides
what failed; resources are released by ``close()``, context managers or
``weakref.finalize`` instead.
"""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import pfnets

SRC = Path(pfnets.__file__).parent  # the package under test
BROAD = {"Exception", "BaseException"}


def _names(node: ast.expr | None) -> set[str]:
    """The exception class names an ``except`` clause catches (empty for a bare one)."""
    if node is None:
        return set()
    items = node.elts if isinstance(node, ast.Tuple) else [node]
    return {n.id if isinstance(n, ast.Name) else ast.unparse(n) for n in items}


def _swallows(handler: ast.ExceptHandler) -> bool:
    """Whether the handler's body does nothing (``pass`` or ``...`` only)."""
    return all(
        isinstance(s, ast.Pass) or (isinstance(s, ast.Expr) and isinstance(s.value, ast.Constant))
        for s in handler.body
    )


def offenders(source: str, name: str) -> list[str]:
    """Every bare ``except:``, broad ``except ...: pass`` and broad except in a ``__del__``."""
    found = []
    tree = ast.parse(source, name)
    for node in ast.walk(tree):
        if isinstance(node, ast.ExceptHandler):
            where = f"{name}:{node.lineno}"
            if node.type is None:
                found.append(f"{where}: bare except")
            elif _names(node.type) & BROAD and _swallows(node):
                found.append(f"{where}: broad except that swallows the error")
        if isinstance(node, ast.FunctionDef) and node.name == "__del__":
            for inner in ast.walk(node):
                if isinstance(inner, ast.ExceptHandler) and (
                    inner.type is None or _names(inner.type) & BROAD
                ):
                    found.append(f"{name}:{inner.lineno}: __del__ catches every exception")
    return found


def test_the_checker_finds_what_it_looks_for():
    bad = (
        "try:\n    f()\nexcept Exception:\n    pass\n"
        "try:\n    f()\nexcept:\n    raise\n"
        "class A:\n    def __del__(self):\n        try:\n            self.close()\n"
        "        except (OSError, BaseException):\n            log()\n"
    )
    assert [o.split(": ", 1)[1] for o in offenders(bad, "x.py")] == [
        "broad except that swallows the error",
        "bare except",
        "__del__ catches every exception",
    ]
    good = "try:\n    f()\nexcept Exception as e:\n    raise RuntimeError(e) from e\n"
    assert offenders(good, "y.py") == []


def test_no_swallowed_exceptions_in_the_package():
    found = []
    for path in sorted(SRC.rglob("*.py")):
        found += offenders(path.read_text(), str(path.relative_to(SRC.parent)))
    assert not found, found


def test_viz_leaves_the_users_matplotlib_backend_alone(tmp_path):
    """Importing pfnets.viz and drawing with it keeps the backend a user chose (here svg)."""
    script = (
        "import matplotlib, sys\n"
        "before = matplotlib.get_backend()\n"
        "import pfnets.viz as viz\n"
        "viz.plot_learning_curve([{'loss': 1.0, 'rmse_cm': 2.0}] * 3, sys.argv[1])\n"
        "print(before, matplotlib.get_backend())\n"
    )
    png = tmp_path / "curve.png"
    env = {**os.environ, "MPLBACKEND": "svg", "PYTHONPATH": str(SRC.parent)}
    done = subprocess.run(
        [sys.executable, "-c", script, str(png)], env=env, capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["svg", "svg"]
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def private_uses(source: str) -> list[str]:
    """Private names (``_x``, not dunders) read off another object or imported from a module."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Attribute) and node.attr.startswith("_"):
            owner = node.value.id if isinstance(node.value, ast.Name) else ""
            if not node.attr.startswith("__") and owner != "self":
                found.append(f"{ast.unparse(node)} (line {node.lineno})")
        if isinstance(node, ast.ImportFrom):
            found += [f"{node.module}.{a.name}" for a in node.names if a.name.startswith("_")]
    return found


def test_the_command_line_uses_only_public_names():
    assert sorted(private_uses("x = probe._index[0]\nfrom m import _f\ny = self._z\n")) == [
        "m._f",
        "probe._index (line 1)",
    ]
    for name in ("cli.py", "cli_base.py", "cli_robot.py"):
        assert private_uses((SRC / name).read_text()) == [], name


def test_a_forgotten_scene_still_releases_its_pybullet_client(room_plan):
    import gc

    from pfnets.world.bullet import pybullet
    from pfnets.world.scene import HouseScene

    scene = HouseScene(room_plan, furniture=False)
    client, textures = scene.client, Path(scene._texture_dir)
    assert pybullet.getConnectionInfo(client)["isConnected"] and textures.is_dir()
    del scene
    gc.collect()
    assert not pybullet.getConnectionInfo(client)["isConnected"] and not textures.exists()
    with HouseScene(room_plan, furniture=False) as scene:
        client = scene.client
    scene.close()  # a second close does nothing
    assert scene.client == -1 and not pybullet.getConnectionInfo(client)["isConnected"]


# --------------------------------------------------------------------- sizes that read

#: The longest a function's body may be (its docstring not counted), lines.
MAX_FUNCTION_LINES = 60
#: The longest the command line and the log localization may be, lines (issue 30).
MAX_MODULE_LINES = {"cli.py": 600, "cli_robot.py": 400, "robot/log_localization.py": 400}


def _body_lines(node: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    """Lines of a function's body from its first statement after the docstring to its end."""
    body = node.body
    first = body[0]
    if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant):
        if isinstance(first.value.value, str):
            body = body[1:]
    if not body:
        return 0
    return (body[-1].end_lineno or body[-1].lineno) - body[0].lineno + 1


def _long_functions(tree: ast.AST, limit: int) -> list[tuple[int, str, int]]:
    return [
        (node.lineno, node.name, _body_lines(node))
        for node in ast.walk(tree)
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) and _body_lines(node) > limit
    ]


def test_no_function_body_is_over_60_lines():
    long = [
        f"{path.relative_to(SRC)}:{line} {name} ({n} lines)"
        for path in sorted(SRC.rglob("*.py"))
        for line, name, n in _long_functions(ast.parse(path.read_text()), MAX_FUNCTION_LINES)
    ]
    assert not long, f"function bodies over {MAX_FUNCTION_LINES} lines:\n" + "\n".join(long)


def test_the_size_checks_see_a_long_function():
    code = 'def f():\n    """Doc."""\n' + "    x = 1\n" * 61 + "\ndef g():\n    return 1\n"
    assert _long_functions(ast.parse(code), MAX_FUNCTION_LINES) == [(1, "f", 61)]


def test_the_command_line_and_the_log_localization_stay_short():
    for name, limit in MAX_MODULE_LINES.items():
        lines = len((SRC / name).read_text().splitlines())
        assert lines <= limit, f"{name}: {lines} lines, over {limit}"
