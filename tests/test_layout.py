"""The dataset layout (pfnets.data.layout): names round-trip, and it closes no import circle."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
from test_layers import _imports, _modules

from pfnets.data.layout import (
    HOUSE_GLOB,
    house_files,
    house_index,
    house_name,
    house_path,
    is_tfrecord,
    split_tfrecord_files,
)
from pfnets.errors import DatasetError


@pytest.mark.parametrize("index", [0, 7, 12345, 99999, 100000])
def test_house_names_round_trip(tmp_path, index):
    path = house_path(tmp_path, "valid", index)
    assert path == tmp_path / "valid" / house_name(index)
    assert path.match(HOUSE_GLOB)
    assert house_index(path) == index


def test_house_files_are_the_house_files_sorted(tmp_path):
    (tmp_path / "train").mkdir()
    for index in (10, 2, 0):
        house_path(tmp_path, "train", index).write_bytes(b"")
    # What a writer leaves while it writes (pfnets.atomic), and strangers.
    for name in (".house-00003.tmp-99.h5", "house-00004.h5.tmp-99", "notes.h5"):
        (tmp_path / "train" / name).write_bytes(b"")
    assert [house_index(p) for p in house_files(tmp_path / "train")] == [0, 2, 10]
    assert house_files(tmp_path / "missing") == []


@pytest.mark.parametrize("name", ["house-.h5", "house-12.hdf5", "flat-00001.h5", "house-1a.h5"])
def test_other_names_have_no_house_index(name):
    with pytest.raises(DatasetError, match="not a house file name"):
        house_index(name)


def test_tfrecord_names(tmp_path):
    assert is_tfrecord(Path("a.tfrecord")) and is_tfrecord(Path("b.tfrecords"))
    assert not is_tfrecord(Path("house-00000.h5"))
    assert split_tfrecord_files(tmp_path, "test") == [
        tmp_path / "test.tfrecord",
        tmp_path / "test.tfrecords",
    ]


def _data_import_graph() -> dict[str, set[str]]:
    """Each pfnets.data module's pfnets imports, lazy ones included."""
    return {
        name: {module for module, _, _ in _imports(ast.parse(path.read_text()))}
        for path, name in _modules()
        if name.startswith("pfnets.data")
    }


def _reachable(graph: dict[str, set[str]], start: str) -> set[str]:
    seen: set[str] = set()
    todo = [start]
    while todo:
        for module in graph.get(todo.pop(), set()) - seen:
            seen.add(module)
            todo.append(module)
    return seen


def test_no_import_circle_in_data():
    """formats imports tfrecord (lazily); nothing tfrecord imports leads back to formats."""
    graph = _data_import_graph()
    assert "pfnets.data.tfrecord" in graph["pfnets.data.formats"]
    circles = sorted(name for name in graph if name in _reachable(graph, name))
    assert not circles, f"modules that import themselves through others: {circles}"


def test_the_layout_imports_nothing_of_pfnets_but_its_errors():
    assert _data_import_graph()["pfnets.data.layout"] <= {"pfnets.errors"}
