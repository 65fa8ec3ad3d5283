"""The README and every page of ``docs/``: their Python runs, their links resolve.

Every Python code block of ``README.md`` and ``docs/*.md`` runs, as a user would
paste it: each in a fresh namespace, in a temporary working directory where
``data/small`` is the tiny test dataset and ``examples`` the repository's (the examples
read those paths). The
README stays a front page (at most 250 lines, the two set-up commands), every
file it or a docs page names exists in the repository, and the repository
stands on its own (no citation of documents a user does not have) and numbers
the paper's equations one way.
"""

from __future__ import annotations

import re
import sys
import types
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
PAGES = [README, *sorted((ROOT / "docs").rglob("*.md"))]
BLOCKS = [
    (page, i, code)
    for page in PAGES
    for i, code in enumerate(re.findall(r"```python\n(.*?)```", page.read_text(), flags=re.S))
]


def _name(page: Path) -> str:
    return str(page.relative_to(ROOT))


def test_the_readme_and_the_docs_have_python_examples():
    pages = [_name(page) for page, _, _ in BLOCKS]
    assert "README.md" in pages and len(BLOCKS) >= 6, pages


@pytest.mark.parametrize(
    ("page", "index", "code"), BLOCKS, ids=[f"{_name(p)}#{i}" for p, i, _ in BLOCKS]
)
def test_python_block_runs(page, index, code, tiny_dataset, tmp_path, monkeypatch):
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "small").symlink_to(tiny_dataset, target_is_directory=True)
    (tmp_path / "examples").symlink_to(ROOT / "examples", target_is_directory=True)
    monkeypatch.chdir(tmp_path)
    # Run as a user runs it: a module of its own (dataclasses look their module up),
    # without this file's __future__ imports.
    module = types.ModuleType(f"doc_block_{index}")
    monkeypatch.setitem(sys.modules, module.__name__, module)
    compiled = compile(code, f"{_name(page)} python block {index}", "exec", dont_inherit=True)
    exec(compiled, module.__dict__)


def test_the_readme_is_a_front_page():
    text = README.read_text()
    assert len(text.splitlines()) <= 250
    for script in ("scripts/demo.sh", "scripts/test.sh"):
        assert f"bash {script}" in text and (ROOT / script).is_file()
    for page in re.findall(r"`(docs/[\w./-]+\.md)`", text):
        assert (ROOT / page).is_file(), page
    # Every docs page is listed on the front page.
    listed = set(re.findall(r"`(docs/[\w-]+\.md)`", text))
    assert {f"docs/{p.name}" for p in (ROOT / "docs").glob("*.md")} <= listed


#: Backticked paths that name files of the repository (relative to its root).
_CITED = re.compile(r"`((?:docs|results|src|scripts|examples|configs|tests)/[\w./-]+)`")


def test_every_file_the_pages_name_exists():
    missing = []
    for page in PAGES:
        text = page.read_text()
        for target in re.findall(r"\]\(([^)\s]+)\)", text):  # markdown links and pictures
            if "://" not in target and not target.startswith("#"):
                if not (page.parent / target.split("#")[0]).exists():
                    missing.append(f"{_name(page)}: {target}")
        for target in _CITED.findall(text):
            if not any(c in target for c in "*{}") and "NAME" not in target:
                if not (ROOT / target.split("::")[0]).exists():
                    missing.append(f"{_name(page)}: {target}")
    assert not missing, missing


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
