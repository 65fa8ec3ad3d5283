"""``pfnets experiments``: tables of cells, resumable, each cell a ``pfnets evaluate``."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from pfnets import experiments as ex
from pfnets.cli import main
from pfnets.config import apply_overrides, load_yaml
from pfnets.errors import ConfigError
from pfnets.evaluate import evaluate, task_config
from pfnets.experiments import (
    Cell,
    Method,
    Recipe,
    Table,
    builtin_table,
    costs,
    orderings,
    run_table,
    write_report,
)
from pfnets.training import build_model, config_kind, trainer_for

CONFIGS = Path(__file__).resolve().parents[1] / "configs"

#: A tiny LSTM network's recipe: 2 batches of the tiny preset's LIDAR-W.
_RECIPE = """\
kind: lstm-net
model:
  sensor: lidar_w
  observation_width: 0.25
  hidden_size: 16
epochs: 1
batch_size: 2
particles: 8
bptt_steps: 4
lr: 1.0e-3
workers: 0
seed: 0
device: cpu
stop_after_batches: 2
max_valid_batches: 1
"""

_TRACKING = (("steps", 4), ("batch_size", 2), ("max_trajectories", 4))


def _table(tmp_path: Path) -> Table:
    recipe = tmp_path / "lstm.yaml"
    recipe.write_text(_RECIPE)
    lstm = Method(str(tmp_path / "models" / "lstm.pt"), recipe=Recipe(str(recipe)))
    cells = (
        Cell("lstm", "lidar_w", lstm, "tracking", "rmse_cm", 64.4, _TRACKING),
        Cell(
            "odometry-nf", "lidar_w", Method("odometry-nf"), "tracking", "rmse_cm", 109.4, _TRACKING
        ),  # fmt: skip
    )
    return Table("t", "tracking RMSE (cm)", {"lstm": "LSTM", "odometry-nf": "Odometry-NF"},
                 {"lidar_w": "LIDAR-W"}, cells)  # fmt: skip


def _figures(result: dict) -> dict:
    """Each cell's figures (not its seconds, which differ between runs)."""
    cells = result["cells"].items()
    return {k: (v["value"], v["odometry_nf"], v["trajectories"]) for k, v in cells}


def _run(table: Table, data: Path, tmp_path: Path, **kwargs) -> dict:
    return run_table(table, data, tmp_path / "results", runs=tmp_path / "runs", split="valid",
                     progress=False, log=lambda _: None, **kwargs)  # fmt: skip


def test_a_table_trains_what_is_missing_then_resumes_without_retraining(
    tiny_dataset, tmp_path, monkeypatch
):
    table = _table(tmp_path)
    first = _run(table, tiny_dataset, tmp_path)
    model = tmp_path / "models" / "lstm.pt"
    assert first["run"]["trained"] == [str(model)]
    assert sorted(first["run"]["evaluated"]) == ["lstm/lidar_w", "odometry-nf/lidar_w"]
    assert model.exists() and model.with_suffix(".md").exists()
    results = tmp_path / "results"
    assert json.loads((results / "t.json").read_text())["cells"]["lstm/lidar_w"]["value"] > 0
    text = (results / "t.md").read_text()
    assert "(64.4, 0.59x)" in text and "(109.4, 1.00x)" in text

    # A second run retrains nothing and evaluates nothing: every cell has its record.
    def refuse(*args, **kwargs):
        raise AssertionError("retrained a model that exists")

    monkeypatch.setattr(ex, "_train", refuse)
    second = _run(table, tiny_dataset, tmp_path)
    assert second["run"]["reused"] == ["lstm/lidar_w", "odometry-nf/lidar_w"]
    assert second["run"]["evaluated"] == [] and second["run"]["trained"] == []
    assert second["cells"] == first["cells"]  # the same records

    # Half done (one cell's record gone, as after a stop): only that cell runs again.
    (results / "t" / "odometry-nf" / "lidar_w" / "cell.json").unlink()
    third = _run(table, tiny_dataset, tmp_path)
    assert third["run"]["evaluated"] == ["odometry-nf/lidar_w"]
    assert third["run"]["reused"] == ["lstm/lidar_w"]
    assert _figures(third) == _figures(first)  # the same seeds: the same figures


def test_a_cell_equals_a_direct_evaluation_of_its_model(tiny_dataset, tmp_path):
    table = _table(tmp_path)
    result = _run(table, tiny_dataset, tmp_path)
    config = task_config("tracking", split="valid", **dict(_TRACKING))
    direct = evaluate(str(tmp_path / "models" / "lstm.pt"), tiny_dataset, config, progress=False)
    cell = result["cells"]["lstm/lidar_w"]
    assert cell["value"] == pytest.approx(direct["rmse_cm"], rel=1e-6)
    assert cell["odometry_nf"] == pytest.approx(direct["odometry_nf"]["rmse_cm"], rel=1e-6)
    assert cell["trajectories"] == direct["trajectories"] == 2  # the valid split: 2


def test_the_cost_counts_each_evaluation_and_training_stage_once(tiny_dataset, tmp_path):
    import copy

    import torch

    result = _run(_table(tmp_path), tiny_dataset, tmp_path)
    model = tmp_path / "models" / "lstm.pt"
    stages = torch.load(model, map_location="cpu", weights_only=False)["extra"]["stages"]
    trained = sum(s["elapsed_s"] for s in stages)
    evaluated = sum(c["seconds"] for c in result["cells"].values())
    assert trained > 0 and evaluated > 0
    # A second table of the same cells and one cell not measured: nothing counted twice.
    again = copy.deepcopy(result)
    again["cells"]["odometry-nf/lidar_w"]["value"] = None
    cost = costs({"t": result, "u": again})
    t, u, total = cost["tables"]["t"], cost["tables"]["u"], cost["total"]
    assert (t["cells"], t["missing"], t["models"]) == (2, 0, 1)  # Odometry-NF: no training
    assert t["evaluation_s"] == pytest.approx(evaluated)
    assert t["training_s"] == pytest.approx(trained)
    assert (u["cells"], u["missing"], u["evaluation_s"], u["training_s"]) == (1, 1, 0.0, 0.0)
    assert (total["models"], total["missing"]) == (1, 1)
    assert total["evaluation_s"] + total["training_s"] == pytest.approx(evaluated + trained)


def test_a_changed_model_or_setting_is_evaluated_again(tiny_dataset, tmp_path):
    table = _table(tmp_path)
    _run(table, tiny_dataset, tmp_path)
    # Other settings: a record of other settings is not this cell's.
    again = _run(table, tiny_dataset, tmp_path, max_trajectories=2)
    assert sorted(again["run"]["evaluated"]) == ["lstm/lidar_w", "odometry-nf/lidar_w"]
    assert again["cells"]["lstm/lidar_w"]["trajectories"] == 2
    # Another model file (retrained): its cell is evaluated again, Odometry-NF's is kept.
    model = tmp_path / "models" / "lstm.pt"
    model.write_bytes(model.read_bytes() + b"\0")  # another digest, same weights
    third = _run(table, tiny_dataset, tmp_path, max_trajectories=2)
    assert third["run"]["evaluated"] == ["lstm/lidar_w"]


def test_an_earlier_report_of_the_same_evaluation_is_adopted_and_others_are_not(
    tiny_dataset, tmp_path
):
    config = task_config("tracking", split="valid", steps=4, batch_size=2)
    report = tmp_path / "report"
    metrics = evaluate("odometry-nf", tiny_dataset, config, out=report, progress=False)
    method = Method("odometry-nf")
    same = Cell("o", "lidar_w", method, "tracking", "rmse_cm", None,
                (("steps", 4), ("batch_size", 2)), adopt=str(report))  # fmt: skip
    other = Cell("o", "lidar_w", method, "tracking", "rmse_cm", None,
                 (("steps", 3), ("batch_size", 2)), adopt=str(report))  # fmt: skip
    for cell, adopted in ((same, True), (other, False)):
        table = Table("t", "x", {"o": "O"}, {"lidar_w": "L"}, (cell,))
        out = tmp_path / f"adopted-{adopted}"
        result = run_table(table, tiny_dataset, out, split="valid", progress=False,
                           log=lambda _: None)  # fmt: skip
        assert result["run"]["adopted" if adopted else "evaluated"] == ["o/lidar_w"]
        if adopted:
            assert result["cells"]["o/lidar_w"]["value"] == metrics["rmse_cm"]


@pytest.mark.parametrize("name", ["a", "b"])
def test_the_paper_tables_have_every_method_and_sensor(name):
    table = builtin_table(name)
    assert list(table.columns) == list(ex.SENSORS)
    for row in ("pfnet", "hf-e2e", "hf-staged", "lstm-e2e", "lstm-staged", "odometry-nf"):
        assert all(table.cell(row, s) is not None for s in ex.SENSORS), row
    assert [s for s in ex.SENSORS if table.cell("beam", s)] == ["lidar", "lidar_w"]
    paper = {"a": (40.5, 31.5, 92.4, 109.4), "b": (82.6, 86.6, 2.2, 1.1)}[name]
    figures = (table.cell("pfnet", "rgb"), table.cell("pfnet", "lidar_w"),
               table.cell("hf-staged", "lidar_w"), table.cell("odometry-nf", "depth"))  # fmt: skip
    assert tuple(c.paper for c in figures if c is not None) == paper
    metric = {"a": "rmse_cm", "b": "success_rate"}[name]
    assert {c.metric for c in table.cells} == {metric}


def test_table_c_is_pfnet_rgbd_against_k():
    table = builtin_table("c")
    assert list(table.columns) == ["one-room", "two-rooms", "all-rooms"]
    cell = table.cell("k3000", "all-rooms")
    assert cell is not None and cell.paper == 76.3 and dict(cell.overrides)["particles"] == 3000
    assert cell.method.model == "staged-rgbd" and cell.task == "all-rooms"
    rgb = table.cell("rgb-k1000", "one-room")
    assert rgb is not None and rgb.method.model == "staged-rgb" and rgb.paper == 82.6


@pytest.mark.parametrize("row", ["hf-e2e", "hf-staged", "lstm-e2e", "lstm-staged"])
@pytest.mark.parametrize("sensor", ["rgb", "lidar_w"])
def test_every_baseline_recipe_builds_its_model(row, sensor):
    cell = builtin_table("b", configs=CONFIGS).cell(row, sensor)
    assert cell is not None and cell.method.recipe is not None
    recipe = cell.method.recipe
    config_class, _ = trainer_for(config_kind(recipe.config, None))
    config = apply_overrides(load_yaml(config_class, recipe.config), recipe.overrides)
    assert config.model.sensor == sensor and recipe.minutes == 45.0
    model = build_model(config)
    assert model.kind == ("hf-net" if row.startswith("hf") else "lstm-net")
    if row.endswith("staged"):
        assert config.init_from == ("staged-" + sensor.replace("_", "-"),)
        assert {"map_branch", "observation_branch"} <= set(config.freeze)
        assert ("front_end" in config.freeze) == (sensor == "rgb")
    else:
        assert config.init_from == () and config.freeze == ()
        assert not config.model.front_end
    if row == "hf-staged":
        # The staged model's tuned likelihood scale (staged-rgb 0.2, staged-lidar-w 0.1).
        assert math.isclose(config.model.observation_scale, {"rgb": 0.2, "lidar_w": 0.1}[sensor])


def test_unknown_rows_and_columns_are_one_line_errors(tiny_dataset, tmp_path):
    with pytest.raises(ConfigError, match=r"rows: \['nope'\] not in table t"):
        _run(_table(tmp_path), tiny_dataset, tmp_path, rows=["nope"])
    with pytest.raises(ConfigError, match="table: expected one of"):
        builtin_table("d")


def test_the_command_reports_missing_models_without_training(tiny_dataset, tmp_path, capsys):
    code = main(["experiments", "b", "--data", str(tiny_dataset), "--split", "valid",
                 "--out", str(tmp_path / "out"), "--models", str(tmp_path / "none"),
                 "--row", "hf-staged", "--column", "lidar_w", "--no-train", "--quiet"])  # fmt: skip
    assert code == 0
    out = capsys.readouterr()
    assert "hf-net-staged-lidar-w.pt missing" in out.err
    assert "1 missing" in out.out and "0 trained" in out.out
    assert "n/a (2.2)" in (tmp_path / "out" / "b.md").read_text()


def _result(cells: dict) -> dict:
    return {"cells": {k: {"value": v, "odometry_nf": 150.0} for k, v in cells.items()}}


def test_the_orderings_hold_fail_or_stay_open_by_the_cells_measured():
    checks = {o["claim"]: o for o in orderings({
        "a": _result({"pfnet/rgb": 40.0, "hf-e2e/rgb": 90.0, "pfnet/depth": 50.0,
                      "hf-e2e/depth": 45.0}),
        "b": _result({"pfnet/lidar": 80.0, "beam/lidar": 26.0, "pfnet/lidar_w": 89.8,
                      "beam/lidar_w": 94.8}),
        "c": _result({f"k{k}/one-room": v for k, v in
                      ((500, 80.0), (1000, 84.0), (2000, 87.0), (3000, 89.5))}),
    })}  # fmt: skip
    hf = checks["PF-net below the HF net (e2e) in tracking RMSE, all sensors"]
    assert hf["status"] == "fails" and "depth: 50.0 vs 45.0 cm" in hf["detail"]
    assert "not measured yet: rgbd, lidar, lidar_w" in hf["detail"]
    assert checks["PF-net above the beam PF on LIDAR (one-room success)"]["status"] == "holds"
    lidar_w = checks["PF-net at least the beam PF on LIDAR-W (one-room success)"]
    assert lidar_w["status"] == "fails" and "89.8 vs 94.8 %" in lidar_w["detail"]
    assert checks["success grows with K (one-room)"]["status"] == "holds"
    assert checks["success grows with K (two-rooms)"]["status"] == "open"
    k3000 = checks["PF-net at least the paper's at K = 3,000"]
    assert k3000["status"] == "open" and k3000["measured"] == 1


def test_the_report_has_the_tables_the_orderings_and_the_plots(tiny_dataset, tmp_path):
    one_room = (("steps", 4), ("batch_size", 2))
    cells = tuple(
        Cell(row, "lidar_w", method, "one-room", "success_rate", paper, one_room)
        for row, method, paper in (
            ("beam", Method("beam", sensor="lidar_w"), 86.2),
            ("odometry-nf", Method("odometry-nf"), 1.1),
        )
    )
    table = Table("b", "one-room success (%)", builtin_table("b").rows,
                  builtin_table("b").columns, cells)  # fmt: skip
    out = tmp_path / "experiments"
    run_table(table, tiny_dataset, out, split="valid", progress=False, log=lambda _: None)
    report = write_report(out)
    assert report == tmp_path / "REPORT.md"
    text = report.read_text()
    assert "## Table (b): one-room success (%)" in text
    assert "| PF-net at least the beam PF on LIDAR-W (one-room success) | open (0/1) |" in text
    assert (out / "figures" / "b-lidar_w-error.png").exists()
    assert "experiments/b/beam/lidar_w/examples.png" in text
    assert "## What it cost" in text and "| b | 2 | 0 | 0 |" in text
