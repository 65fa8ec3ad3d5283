"""Every Python code block of the README runs, as a user would paste it.

Each block runs in a fresh namespace, in a temporary working directory where
``data/small`` is the tiny test dataset (the README's examples read that path).
A second check: the repository stands on its own (no citation of documents a
user does not have) and numbers the paper's equations one way.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
BLOCKS = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


def test_the_readme_has_python_examples():
    assert len(BLOCKS) >= 4


@pytest.mark.parametrize("index", range(len(BLOCKS)))
def test_readme_block_runs(index, tiny_dataset, tmp_path, monkeypatch):
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "small").symlink_to(tiny_dataset, target_is_directory=True)
    monkeypatch.chdir(tmp_path)
    code = compile(BLOCKS[index], f"README.md python block {index}", "exec")
    exec(code, {"__name__": f"readme_block_{index}"})


def _repository_texts():
    for folder in ("src", "scripts", "docs", "configs", "tests"):
        for path in (ROOT / folder).rglob("*"):
            if path.suffix in (".py", ".md", ".yaml", ".toml", ".sh") and path.is_file():
                yield path
    yield README
    yield ROOT / "pyproject.toml"


def test_the_repository_cites_only_its_own_documents():
    this = Path(__file__).resolve()
    offenders = []
    for path in _repository_texts():
        if path.resolve() == this:
            continue
        text = path.read_text()
        for needle in ("REFERENCE.md", "DESIGN.md", "STYLE.md", "../shared", "eq. 10", "eqs. 8-9"):
            if needle in text:
                offenders.append(f"{path.relative_to(ROOT)}: {needle}")
    assert not offenders, offenders
    for doc in ("network", "conventions", "evaluation", "training", "design"):
        assert (ROOT / "docs" / f"{doc}.md").stat().st_size > 1000
