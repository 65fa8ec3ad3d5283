"""The paper's experiments as tables of cells, resumable: ``pfnets experiments TABLE|all``.

Karkus, Hsu and Lee (CoRL 2018) compare PF-net with a histogram-filter (HF) network, an
LSTM network, a particle filter with AMCL's beam model and odometry alone (Odometry-NF)
for five sensors (their Table 1). Here each of those tables is a :class:`Table` of
:class:`Cell` s, and each cell is one ``pfnets evaluate`` of one model on one task:

- (a) ``tracking``: tracking RMSE (cm, and as a multiple of Odometry-NF's on the same
  trajectories), methods x RGB, depth, RGB-D, LIDAR, LIDAR-W;
- (b) ``one-room``: one-room success (%), the same rows and columns;
- (c) ``particles``: PF-net RGB-D success (%) for K = 500 ... 3,000 x one room, two
  rooms, all rooms (RGB beside it at K = 1,000, and K = 5,000 past the paper).

A cell's model is a :class:`Method`: a shipped model or model file (the PF-nets, the
floor-plan-depth localizers), a classical filter with its settings (the beam PF, its
``sigma_hit`` tuned on the validation split), or a learned baseline with a
:class:`Recipe` that trains it when its file is missing (the HF and LSTM networks, each
two ways: as the paper trained them, end to end from scratch, and on the staged
recipe's shared per-frame encoders, training only what is their own).

:func:`run_table` evaluates every cell that has no up-to-date result and keeps the rest:
a cell's record (``<out>/<table>/<row>/<column>/cell.json``, beside ``pfnets evaluate``'s
report) names what it measured (the model file's SHA-256, the evaluation settings, the
data), so a stopped run goes on where it stopped, a retrained model is evaluated again,
and nothing is retrained once its model file exists (a training stopped part-way
resumes from its checkpoint). It writes ``<out>/<table>.json`` and ``<out>/<table>.md``,
the paper's figure beside ours in every cell.
"""

from __future__ import annotations

import hashlib
import json
import re
import shutil
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from pfnets.atomic import atomic_write_text
from pfnets.errors import ConfigError

__all__ = [
    "SENSORS",
    "SENSOR_TITLES",
    "Recipe",
    "Method",
    "Cell",
    "Table",
    "TABLES",
    "table_names",
    "builtin_table",
    "run_table",
    "table_markdown",
    "model_digest",
    "orderings",
    "costs",
    "write_report",
    "run_tables",
]

#: The paper's five sensors, in its column order, and their titles.
SENSORS = ("rgb", "depth", "rgbd", "lidar", "lidar_w")
SENSOR_TITLES = {"rgb": "RGB", "depth": "Depth", "rgbd": "RGB-D", "lidar": "LIDAR",
                 "lidar_w": "LIDAR-W"}  # fmt: skip

#: The beam PF's ``sigma_hit`` (m) per scan, tuned on the validation split
#: (``scripts/calibrate_gen5.py``; results/classical/gen5-calibration).
BEAM_SIGMA_HIT = {"lidar": 0.2, "lidar_w": 0.8}

#: The paper's figures (House3D), by table, row key and column key.
PAPER: dict[str, dict[str, dict[str, float]]] = {
    "a": {
        "pfnet": dict(zip(SENSORS, (40.5, 35.9, 33.3, 48.3, 31.5), strict=True)),
        "hf-e2e": dict(zip(SENSORS, (92.0, 91.6, 89.8, 95.6, 92.4), strict=True)),
        "lstm-e2e": dict(zip(SENSORS, (66.9, 58.8, 60.3, 74.2, 64.4), strict=True)),
        "beam": {"lidar": 81.3, "lidar_w": 31.3},
        "odometry-nf": dict.fromkeys(SENSORS, 109.4),
    },
    "b": {
        "pfnet": dict(zip(SENSORS, (82.6, 84.0, 84.3, 69.4, 86.6), strict=True)),
        "hf-e2e": dict(zip(SENSORS, (2.7, 2.9, 4.5, 1.6, 2.2), strict=True)),
        "lstm-e2e": dict(zip(SENSORS, (21.1, 24.4, 23.4, 17.2, 22.2), strict=True)),
        "beam": {"lidar": 25.1, "lidar_w": 86.2},
        "odometry-nf": dict.fromkeys(SENSORS, 1.1),
    },
    "c": {
        "k500": {"one-room": 80.0, "two-rooms": 70.5, "all-rooms": 46.1},
        "k1000": {"one-room": 84.3, "two-rooms": 80.1, "all-rooms": 57.9},
        "k2000": {"one-room": 87.3, "two-rooms": 84.8, "all-rooms": 68.5},
        "k3000": {"one-room": 89.0, "two-rooms": 85.9, "all-rooms": 76.3},
        "rgb-k1000": {"one-room": 82.6},
    },
}


@dataclass(frozen=True)
class Recipe:
    """How a learned baseline's model is made when its file is missing.

    Attributes:
        config: the training config (YAML) the run starts from, a path.
        overrides: ``key=value`` items applied to it (the sensor's settings).
        minutes: the training budget (``max_minutes``); None: the config's.
    """

    config: str
    overrides: tuple[str, ...] = ()
    minutes: float | None = None


@dataclass(frozen=True)
class Method:
    """What one cell evaluates.

    Attributes:
        model: a shipped model name, a model file's path, or a kind used as built
            (``beam``, ``likelihood-field``, ``odometry-nf``).
        items: ``key=value`` settings of a classical filter (ClassicalConfig keys).
        sensor: a classical filter's scan (``lidar`` or ``lidar_w``).
        recipe: how to train ``model`` (a file path) when it does not exist yet.
    """

    model: str
    items: tuple[str, ...] = ()
    sensor: str | None = None
    recipe: Recipe | None = None


@dataclass(frozen=True)
class Cell:
    """One table cell: ``method`` evaluated on ``task`` (``overrides``: EvalConfig fields
    beyond the task's defaults, e.g. ``particles``), its figure ``metric`` of the metrics
    (``rmse_cm`` or ``success_rate``), the paper's figure beside it (None: the paper has
    none). ``adopt``: a ``pfnets evaluate`` report folder that may already hold this
    cell's evaluation (its ``metrics.json`` is taken when it is of the same model config,
    data, split and settings: see :func:`run_table`)."""

    row: str
    column: str
    method: Method
    task: str
    metric: str
    paper: float | None = None
    overrides: tuple[tuple[str, Any], ...] = ()
    adopt: str | None = None


@dataclass(frozen=True)
class Table:
    """A table: its cells, row and column titles (in order), a caption."""

    name: str
    title: str
    rows: dict[str, str]
    columns: dict[str, str]
    cells: tuple[Cell, ...]
    caption: str = ""

    def cell(self, row: str, column: str) -> Cell | None:
        """The cell at (row, column), None when the table has none there."""
        for c in self.cells:
            if (c.row, c.column) == (row, column):
                return c
        return None


# --------------------------------------------------------------------- the paper's tables
def _staged(sensor: str) -> str:
    return "staged-" + sensor.replace("_", "-")


def _baseline(kind: str, recipe: str, sensor: str, models: Path, configs: Path,
              minutes: float) -> Method:  # fmt: skip
    """The HF or LSTM network (``kind``) for ``sensor``, made by ``recipe`` (``e2e``: end to
    end from scratch, the paper's; ``staged``: on the staged PF-net's per-frame encoders,
    kept fixed, training only the baseline's own parts)."""
    from pfnets.shipped import shipped_models

    camera = sensor in ("rgb", "depth", "rgbd")
    items = [f"model.sensor={sensor}", "model.map_mode=walls"]
    staged = shipped_models().get(_staged(sensor))
    if recipe == "staged" and kind == "hf-net" and staged is not None:
        # The staged model's tuned likelihood scale: the HF net scores cells with its network.
        items.append(f"model.observation_scale={staged.config['observation_scale']}")
    if recipe == "staged":
        # The staged model's encoders, fixed: the front end (cameras), the map branch and
        # the observation branch; what is left is the baseline's own.
        frozen = ["map_branch", "observation_branch", *(["front_end"] if camera else [])]
        items += [f"model.front_end={str(camera).lower()}", f"init_from=[{_staged(sensor)}]",
                  f"freeze=[{', '.join(frozen)}]"]  # fmt: skip
    else:
        items += ["model.front_end=false", "init_from=[]", "freeze=[]"]
    name = f"{kind}-{recipe}-{sensor.replace('_', '-')}"
    return Method(
        str(models / f"{name}.pt"),
        recipe=Recipe(str(configs / f"experiments/{kind}-{recipe}.yaml"), tuple(items), minutes),
    )


def _report_of(method: Method, sensor: str, task: str) -> str | None:
    """Where ``scripts/ship_all.sh`` and ``scripts/beam_reference.py`` wrote this cell's
    evaluation before the experiments existed (None: nowhere)."""
    if method.model.startswith(("staged-", "floorplan-depth-")):
        return f"results/{method.model}/{task}"
    if method.model == "beam":
        return f"results/classical/gen5/test-{sensor}-{task}"
    return None


def builtin_table(
    name: str,
    models: str | Path = "results/experiments/models",
    configs: str | Path = "configs",
    minutes: float = 45.0,
) -> Table:
    """The paper's table ``name`` (``a``, ``b`` or ``c``; see the module), its baselines'
    model files under ``models`` (trained there by the recipes of ``configs/experiments``,
    each within ``minutes``)."""
    if name in ("a", "b"):
        return _methods_table(name, Path(models), Path(configs), minutes)
    if name == "c":
        return _particles_table()
    raise ConfigError(f"table: expected one of {list(table_names())} or all, got {name!r}")


#: Tables (a) and (b): their rows, in order.
_METHOD_ROWS = {
    "pfnet": "PF-net (staged)",
    "hf-e2e": "HF network (end to end)",
    "hf-staged": "HF network (staged encoders)",
    "lstm-e2e": "LSTM network (end to end)",
    "lstm-staged": "LSTM network (staged encoders)",
    "beam": "PF (beam model)",
    "floorplan-depth": "floor-plan depth (ours, not in the paper)",
    "odometry-nf": "Odometry-NF",
}


def _sensor_methods(sensor: str, models: Path, configs: Path, minutes: float) -> dict[str, Method]:
    """Each row's method for one sensor (the beam PF on scans only, floor-plan depth on
    RGB and depth only)."""
    methods = {
        "pfnet": Method(_staged(sensor)),
        "hf-e2e": _baseline("hf-net", "e2e", sensor, models, configs, minutes),
        "hf-staged": _baseline("hf-net", "staged", sensor, models, configs, minutes),
        "lstm-e2e": _baseline("lstm-net", "e2e", sensor, models, configs, minutes),
        "lstm-staged": _baseline("lstm-net", "staged", sensor, models, configs, minutes),
        "odometry-nf": Method("odometry-nf"),
    }
    if sensor in BEAM_SIGMA_HIT:
        methods["beam"] = Method("beam", (f"sigma_hit={BEAM_SIGMA_HIT[sensor]}",), sensor=sensor)
    if sensor in ("rgb", "depth"):
        methods["floorplan-depth"] = Method(f"floorplan-depth-{sensor}")
    return methods


def _methods_table(name: str, models: Path, configs: Path, minutes: float) -> Table:
    """Table (a) (tracking RMSE) or (b) (one-room success): methods x sensors."""
    task, metric = ("tracking", "rmse_cm") if name == "a" else ("one-room", "success_rate")
    cells = []
    for s in SENSORS:
        methods = _sensor_methods(s, models, configs, minutes)
        for row in _METHOD_ROWS:
            if row in methods:
                # The paper trained its baselines one way: its figure stands beside both.
                paper = PAPER[name].get(row.replace("-staged", "-e2e"), {}).get(s)
                cells.append(Cell(row, s, methods[row], task, metric, paper,
                                  adopt=_report_of(methods[row], s, task)))  # fmt: skip
    title = "tracking RMSE (cm)" if name == "a" else "one-room success (%)"
    caption = (
        "Tracking: 24 steps from the true pose's neighbourhood, K = 300, no resampling; "
        "RMSE over all trajectories and steps, and its ratio to Odometry-NF's."
        if name == "a"
        else "One room: K = 1,000 particles uniform over the true pose's room, 100 steps, "
        "success when the error stays below 1 m over the last 25 steps."
    )
    return Table(name, title, dict(_METHOD_ROWS), dict(SENSOR_TITLES), tuple(cells), caption)


def _particles_table() -> Table:
    """Table (c): PF-net RGB-D success against K, one room, two rooms, all rooms."""
    tasks = {"one-room": "one room", "two-rooms": "two rooms", "all-rooms": "all rooms"}
    rows = {f"k{k}": f"K = {k:,}" for k in (500, 1000, 2000, 3000)}
    # Past the paper, each in its own row: more particles, resampling only where the
    # ESS / K falls below a half, KLD-sampling (100 to 5,000 particles, from 1,000),
    # random-particle injection.
    rows["k5000"] = "K = 5,000 (past the paper)"
    rows["k1000-ess"] = "K = 1,000, resampling at ESS < K/2 (past the paper)"
    rows["k1000-kld"] = "K = 1,000, KLD-sampling up to 5,000 (past the paper)"
    rows["k1000-inject"] = "K = 1,000, random-particle injection (past the paper)"
    rows["rgb-k1000"] = "RGB, K = 1,000"
    extra = {"k1000-ess": (("resample_ess", 0.5),), "k1000-kld": (("kld_max", 5000),),
             "k1000-inject": (("inject", True),)}  # fmt: skip
    cells = []
    for row in rows:
        model = _staged("rgb") if row.startswith("rgb") else _staged("rgbd")
        k = int(row.split("k", 1)[1].split("-")[0])
        for task in tasks if not row.startswith("rgb") else ("one-room",):
            paper = PAPER["c"].get(row, {}).get(task)
            overrides = (("particles", k), *extra.get(row, ()))
            # K = 1,000 one room is the table (b) cell of the same model: its report.
            plain = row in ("k1000", "rgb-k1000") and task == "one-room"
            adopt = _report_of(Method(model), "", task) if plain else None
            cells.append(Cell(row, task, Method(model), task, "success_rate", paper,
                              overrides, adopt=adopt))  # fmt: skip
    caption = ("PF-net RGB-D success for K particles uniform over one room, two rooms or "
               "every room; 100 steps.")  # fmt: skip
    return Table("c", "PF-net success (%) against K", rows, tasks, tuple(cells), caption)


def table_names() -> tuple[str, ...]:
    """The built-in tables."""
    return ("a", "b", "c")


TABLES = table_names()


# --------------------------------------------------------------------- running
def model_digest(path: str | Path) -> str:
    """The SHA-256 of a model file (what a cell's record names, so that a retrained model
    is evaluated again)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _model_file(method: Method) -> Path | None:
    """The file a method's model lives in: a path, a shipped model's file, or None (a
    kind used as built)."""
    from pfnets.shipped import shipped_models

    shipped = shipped_models()
    if method.model in shipped:
        return shipped[method.model].path
    if method.model in ("beam", "likelihood-field", "odometry-nf"):
        return None
    return Path(method.model)


def _train(method: Method, data: str, runs: Path, progress: bool) -> dict[str, Any]:
    """Train ``method``'s model by its recipe into ``runs/<name>/`` (resuming a stopped
    run), then copy the model to ``method.model`` with a card beside it."""
    from pfnets.atomic import atomic_path
    from pfnets.config import apply_overrides, load_yaml
    from pfnets.training import config_kind, trainer_for

    recipe = method.recipe
    if recipe is None:
        raise ConfigError(f"model: {method.model} is missing and has no recipe to make it")
    target = Path(method.model)
    out = runs / target.stem
    kind = config_kind(recipe.config, None)
    config_class, run = trainer_for(kind)
    config = load_yaml(config_class, recipe.config)
    resume = (out / "checkpoint.pt").exists()
    if out.exists() and not resume:
        # A run stopped before its first checkpoint left nothing to resume: start afresh.
        shutil.rmtree(out)
    budget = []
    if recipe.minutes is not None:
        # The budget is the model's, not this process's: a resumed run gets what is left
        # (at least a few seconds, to finish and write the model).
        spent = _elapsed_minutes(out / "checkpoint.pt") if resume else 0.0
        budget = [f"max_minutes={max(recipe.minutes - spent, 0.1):.3f}"]
    config = apply_overrides(config, [*recipe.overrides, f"data={data}", *budget])
    summary = run(config, out, resume=resume, progress=progress)
    target.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(target) as tmp:
        shutil.copyfile(out / "model.pt", tmp)
    card = [
        f"# {target.stem}",
        "",
        f"Made by `pfnets experiments` from `{recipe.config}` with "
        f"`{' '.join(recipe.overrides)}` on `{data}` (training split; validation for the "
        f"selection), within {recipe.minutes} minutes of training.",
        "",
        f"- kind: {kind}; trained {summary.get('global_step')} steps "
        f"({summary.get('epoch')} whole epochs), {summary.get('elapsed_s', 0):.0f} s "
        "(the budget is checked after each batch)",
        f"- run directory (checkpoints, logs): `{out}`",
    ]
    atomic_write_text(target.with_suffix(".md"), "\n".join(card) + "\n")
    return summary


def _elapsed_minutes(checkpoint: Path) -> float:
    """The training minutes a run's checkpoint has recorded."""
    import torch

    state = torch.load(checkpoint, map_location="cpu", weights_only=False)
    return float(state.get("elapsed_s", 0.0)) / 60


def _eval_config(cell: Cell, split: str, max_trajectories: int | None) -> Any:
    from pfnets.evaluate import task_config

    overrides = dict(cell.overrides)
    if max_trajectories is not None:
        overrides["max_trajectories"] = max_trajectories
    return task_config(cell.task, split=split, **overrides)


def _open(method: Method) -> Any:
    from pfnets.localization import open_model

    if method.sensor:
        return open_model(method.model, items=method.items, sensor=method.sensor)
    return open_model(method.model, items=method.items)


@dataclass
class _Outcome:
    """What :func:`run_table` did: cells evaluated, adopted (an earlier report of the same
    evaluation), reused (their own record), missing; models trained."""

    evaluated: list[str] = field(default_factory=list)
    adopted: list[str] = field(default_factory=list)
    reused: list[str] = field(default_factory=list)
    missing: list[str] = field(default_factory=list)
    trained: list[str] = field(default_factory=list)


def run_table(
    table: Table,
    data: str | Path,
    out: str | Path = "results/experiments",
    *,
    runs: str | Path = "runs/experiments",
    split: str = "test",
    train: bool = True,
    max_trajectories: int | None = None,
    rows: Sequence[str] | None = None,
    columns: Sequence[str] | None = None,
    progress: bool = True,
    log: Callable[[str], None] = print,
    workers: int = 1,
) -> dict[str, Any]:
    """Evaluate (and, with ``train``, make) every cell of ``table`` that has no up-to-date
    record under ``out/<table>/``; write ``out/<table>.json`` and ``out/<table>.md``.
    ``workers``: processes per evaluation (:func:`~pfnets.evaluate.evaluate`; not part of
    a cell's record: a speed setting, whose figures differ from one process's only by
    float rounding).

    ``rows`` / ``columns`` limit the work to those cells (the files still show every
    cell that has a record). ``max_trajectories`` evaluates that many trajectories per
    cell, evenly spread (None: all). Returns the table's JSON: every cell's figure,
    the paper's, the evaluation's metrics, and what this call evaluated, reused,
    trained, or could not make.
    """
    data, out, runs = str(data), Path(out), Path(runs)
    for given, known, what in ((rows, table.rows, "rows"), (columns, table.columns, "columns")):
        unknown = sorted(set(given or ()) - set(known))
        if unknown:
            raise ConfigError(f"{what}: {unknown} not in table {table.name} (has {list(known)})")
    outcome = _Outcome()
    for cell in table.cells:
        if (rows and cell.row not in rows) or (columns and cell.column not in columns):
            continue
        name = f"{cell.row}/{cell.column}"
        where = out / table.name / cell.row / cell.column
        method = cell.method
        file = _model_file(method)
        if file is not None and not file.exists():
            if method.recipe is None or not train:
                why = "no recipe" if method.recipe is None else "not trained (train=False)"
                log(f"{table.name} {name}: {file} missing ({why})")
                outcome.missing.append(name)
                continue
            log(f"{table.name} {name}: training {file} ({method.recipe.config})")
            _train(method, data, runs, progress)
            outcome.trained.append(str(file))
        config = _eval_config(cell, split, max_trajectories)
        spec = {
            "table": table.name, "row": cell.row, "column": cell.column,
            "model": method.model, "items": list(method.items), "sensor": method.sensor,
            "model_sha256": model_digest(file) if file is not None else None,
            "data": data, "eval": asdict(config), "metric": cell.metric,
        }  # fmt: skip
        record_path = where / "cell.json"
        if record_path.exists():
            record = json.loads(record_path.read_text())
            old = record.get("spec", {})
            if {**old, "eval": _with_defaults(old.get("eval", {}))} == spec:
                outcome.reused.append(name)
                continue
        model = _open(method)
        metrics = _adoptable(cell, model, data, config)
        if metrics is not None:
            log(f"{table.name} {name}: taking {cell.adopt}/metrics.json (same model and settings)")
        else:
            log(f"{table.name} {name}: evaluating {method.model} on {cell.task} ({split})")
            from pfnets.evaluate import evaluate

            metrics = evaluate(model, data, config, out=where, progress=progress,
                               workers=workers)  # fmt: skip
        record = {"spec": spec, "value": _figure(metrics, cell.metric), "metrics": metrics,
                  "report": cell.adopt if metrics.get("adopted") else str(where)}  # fmt: skip
        where.mkdir(parents=True, exist_ok=True)
        atomic_write_text(record_path, json.dumps(record, indent=1) + "\n")
        (outcome.adopted if metrics.get("adopted") else outcome.evaluated).append(name)
    result = {**_collect(table, out), "data": data, "split": split, "run": asdict(outcome)}
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / f"{table.name}.json", json.dumps(result, indent=1) + "\n")
    atomic_write_text(out / f"{table.name}.md", table_markdown(table, result))
    return result


def _with_defaults(settings: dict[str, Any]) -> dict[str, Any]:
    """Evaluation settings as recorded, with the EvalConfig fields added since (absent
    from older records) at their defaults: a setting that did not exist then was off."""
    from dataclasses import fields

    from pfnets.evaluate import EvalConfig

    return {**{f.name: f.default for f in fields(EvalConfig)}, **settings}


def _adoptable(cell: Cell, model: Any, data: str, config: Any) -> dict[str, Any] | None:
    """The metrics of ``cell.adopt``'s report when it evaluated this cell: the same model
    kind and config (weights are not recorded there; the shipped models' reports were
    written after their files, by the same script), data, and evaluation settings (a
    ``max_trajectories`` of at least the split's size reads as all). None otherwise."""
    from pfnets.config import to_dict
    from pfnets.data.protocol import spread_indices

    if cell.adopt is None or not (Path(cell.adopt) / "metrics.json").exists():
        return None
    metrics = json.loads((Path(cell.adopt) / "metrics.json").read_text())

    def settings(values: dict[str, Any], total: int) -> dict[str, Any]:
        out = dict(values)
        if out.get("max_trajectories") is not None and out["max_trajectories"] >= total:
            out["max_trajectories"] = None
        return out

    from pfnets.data import open_dataset

    # The split's size: a report of some trajectories is not a cell of all of them.
    total = len(open_dataset(data, config.split, sensors=model.sensors,
                             map_channels=model.map_channels))  # fmt: skip
    same = (
        int(metrics.get("trajectories", -1)) == len(spread_indices(total, config.max_trajectories))
        and metrics.get("model_kind") == model.kind
        and metrics.get("model_config") == to_dict(model.config)
        and Path(metrics.get("data", "")) == Path(data)
        and settings(_with_defaults(metrics.get("config", {})), total)
        == settings(asdict(config), total)
    )
    return {**metrics, "adopted": True} if same else None


def _figure(metrics: dict[str, Any], metric: str) -> float:
    """The cell's figure: RMSE in cm, or success in percent."""
    value = float(metrics[metric])
    return 100 * value if metric == "success_rate" else value


def _collect(table: Table, out: Path) -> dict[str, Any]:
    """Every cell's record under ``out/<table>/`` (those that have one) as the table's JSON."""
    cells: dict[str, Any] = {}
    for cell in table.cells:
        path = out / table.name / cell.row / cell.column / "cell.json"
        entry: dict[str, Any] = {"row": cell.row, "column": cell.column, "paper": cell.paper,
                                 "metric": cell.metric, "value": None}  # fmt: skip
        if path.exists():
            record = json.loads(path.read_text())
            m = record["metrics"]
            entry.update(
                value=record["value"],
                model=record["spec"]["model"],
                trajectories=m["trajectories"],
                seconds=m.get("seconds"),
                report=record.get("report"),
                odometry_nf=_figure(m["odometry_nf"], cell.metric),
            )
        cells[f"{cell.row}/{cell.column}"] = entry
    return {"table": table.name, "title": table.title, "caption": table.caption,
            "rows": table.rows, "columns": table.columns, "cells": cells}  # fmt: skip


def table_markdown(table: Table, result: dict[str, Any]) -> str:
    """The table as Markdown: ours, then the paper's figure in parentheses, in every cell
    (tracking also as a multiple of Odometry-NF's RMSE on the same trajectories)."""
    lines = [f"# Table ({table.name}): {table.title}", "", table.caption, "",
             f"Ours on `{result.get('data')}`, {result.get('split')} split (the paper's House3D "
             "figure in parentheses; - : no cell; n/a: not made yet).", ""]  # fmt: skip
    lines.append("| | " + " | ".join(table.columns.values()) + " |")
    lines.append("|---" * (len(table.columns) + 1) + "|")
    for row, title in table.rows.items():
        parts = []
        for column in table.columns:
            cell = table.cell(row, column)
            if cell is None:
                parts.append("-")
                continue
            entry = result["cells"].get(f"{row}/{column}", {"value": None})
            parts.append(_cell_text(entry, cell))
        lines.append(f"| {title} | " + " | ".join(parts) + " |")
    counts = {e["trajectories"] for e in result["cells"].values() if e["value"] is not None}
    if counts:
        lines += ["", f"Trajectories per cell: {', '.join(str(c) for c in sorted(counts))}."]
    return "\n".join(lines) + "\n"


def _cell_text(entry: dict[str, Any], cell: Cell) -> str:
    paper = "" if cell.paper is None else f" ({cell.paper:.1f})"
    if entry["value"] is None:
        return "n/a" + paper
    value = entry["value"]
    if cell.metric == "rmse_cm":
        ratio = value / entry["odometry_nf"] if entry["odometry_nf"] else float("nan")
        paper_ratio = (
            "" if cell.paper is None else f" ({cell.paper:.1f}, {cell.paper / 109.4:.2f}x)"
        )
        return f"{value:.1f}, {ratio:.2f}x{paper_ratio}"
    return f"{value:.1f}{paper}"


# --------------------------------------------------------------------- the report
def _value(result: dict[str, Any] | None, row: str, column: str) -> float | None:
    if result is None:
        return None
    entry = result["cells"].get(f"{row}/{column}")
    return None if entry is None else entry["value"]


def _ratio(result: dict[str, Any] | None, row: str, column: str) -> float | None:
    if result is None:
        return None
    entry = result["cells"].get(f"{row}/{column}")
    if entry is None or entry["value"] is None or not entry.get("odometry_nf"):
        return None
    return float(entry["value"]) / float(entry["odometry_nf"])


def _check(claim: str, pairs: Sequence[tuple[str, float | None, float | None]],
           better: Callable[[float, float], bool], unit: str) -> dict[str, Any]:  # fmt: skip
    """One ordering claim over (label, ours, other) pairs: ``holds`` when every measured
    pair has ``better(ours, other)``, ``fails`` when one does not (with by how much),
    ``open`` while a pair is not measured."""
    measured = [(label, a, b) for label, a, b in pairs if a is not None and b is not None]
    failed = [(label, a, b) for label, a, b in measured if not better(a, b)]
    status = "fails" if failed else ("holds" if len(measured) == len(pairs) else "open")
    detail = "; ".join(f"{label}: {a:.1f} vs {b:.1f} {unit}" for label, a, b in failed)
    missing = [label for label, a, b in pairs if a is None or b is None]
    if missing:
        detail = (detail + "; " if detail else "") + f"not measured yet: {', '.join(missing)}"
    return {"claim": claim, "status": status, "detail": detail,
            "measured": len(measured), "pairs": len(pairs)}  # fmt: skip


def _lower(x: float, y: float) -> bool:
    return x <= y


def _higher(x: float, y: float) -> bool:
    return x >= y


def _strictly_higher(x: float, y: float) -> bool:
    return x > y


#: A claim: its statement, its (label, ours, other) pairs, the comparison, the unit.
_Claim = tuple[
    str, list[tuple[str, float | None, float | None]], Callable[[float, float], bool], str
]


def _method_claims(a: dict[str, Any] | None, b: dict[str, Any] | None) -> list[_Claim]:
    """PF-net against the learned baselines, the beam PF, and RGB-D against RGB and depth."""
    claims: list[_Claim] = []
    for base in ("hf", "lstm"):
        for recipe in ("e2e", "staged"):
            row, net = f"{base}-{recipe}", f"the {base.upper()} net ({recipe})"
            claims.append((f"PF-net below {net} in tracking RMSE, all sensors",
                           [(s, _value(a, "pfnet", s), _value(a, row, s)) for s in SENSORS],
                           _lower, "cm"))  # fmt: skip
            claims.append((f"PF-net above {net} one-room success, all sensors",
                           [(s, _value(b, "pfnet", s), _value(b, row, s)) for s in SENSORS],
                           _higher, "%"))  # fmt: skip
    lidar = [("lidar", _value(b, "pfnet", "lidar"), _value(b, "beam", "lidar"))]
    lidar_w = [("lidar_w", _value(b, "pfnet", "lidar_w"), _value(b, "beam", "lidar_w"))]
    fused = ("rgb", "depth")
    claims += [
        ("PF-net above the beam PF on LIDAR (one-room success)", lidar, _strictly_higher, "%"),
        ("PF-net at least the beam PF on LIDAR-W (one-room success)", lidar_w, _higher, "%"),
        ("RGB-D at least RGB and depth (one-room success)",
         [(s, _value(b, "pfnet", "rgbd"), _value(b, "pfnet", s)) for s in fused], _higher, "%"),
        ("RGB-D at least RGB and depth (tracking RMSE)",
         [(s, _value(a, "pfnet", "rgbd"), _value(a, "pfnet", s)) for s in fused], _lower, "cm"),
    ]  # fmt: skip
    return claims


def _paper_claims(
    a: dict[str, Any] | None, b: dict[str, Any] | None, c: dict[str, Any] | None
) -> list[_Claim]:
    """Success growing with K, and PF-net's cells at least the paper's."""
    ks = ("k500", "k1000", "k2000", "k3000")
    tasks = ("one-room", "two-rooms", "all-rooms")
    claims: list[_Claim] = [
        (f"success grows with K ({task})",
         [(f"{ks[i + 1]} vs {ks[i]}", _value(c, ks[i + 1], task), _value(c, ks[i], task))
          for i in range(len(ks) - 1)], _higher, "%")
        for task in tasks
    ]  # fmt: skip
    odometry = PAPER["a"]["odometry-nf"]["rgb"]
    claims += [
        ("PF-net at least the paper's, tracking (x Odometry-NF)",
         [(s, _ratio(a, "pfnet", s), PAPER["a"]["pfnet"][s] / odometry) for s in SENSORS],
         _lower, "x"),
        ("PF-net at least the paper's, one-room success",
         [(s, _value(b, "pfnet", s), PAPER["b"]["pfnet"][s]) for s in SENSORS], _higher, "%"),
        ("PF-net at least the paper's at K = 3,000",
         [(t, _value(c, "k3000", t), PAPER["c"]["k3000"][t]) for t in tasks], _higher, "%"),
    ]  # fmt: skip
    return claims


def orderings(results: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """The paper's orderings checked on the tables' results (``a``, ``b``, ``c``; any may be
    missing): each claim ``holds``, ``fails`` (the pairs that break it, by how much) or is
    ``open`` (pairs not measured yet)."""
    a, b, c = results.get("a"), results.get("b"), results.get("c")
    return [_check(*claim) for claim in (*_method_claims(a, b), *_paper_claims(a, b, c))]


def _plot_errors(result: dict[str, Any], out: Path, column: str, path: Path) -> Path | None:
    """Error against time step, one line per method of ``column`` (from each cell's report)."""
    from pfnets.viz import new_figure, save_figure

    fig = new_figure(figsize=(6.4, 3.6))
    ax = fig.add_subplot(1, 1, 1)
    drawn = 0
    for row, title in result["rows"].items():
        entry = result["cells"].get(f"{row}/{column}")
        if entry is None or entry["value"] is None:
            continue
        report = _report_dir(out, result["table"], row, column)
        metrics = json.loads((report / "metrics.json").read_text())
        ax.plot(metrics["error_per_step_cm"], label=title)
        drawn += 1
    if not drawn:
        return None
    ax.set_xlabel("time step")
    ax.set_ylabel("mean position error (cm)")
    ax.set_title(f"table ({result['table']}), {result['columns'][column]}")
    ax.legend(fontsize=7)
    return save_figure(fig, path)


def _report_dir(out: Path, table: str, row: str, column: str) -> Path:
    """The folder of a cell's evaluation report (its own, or the adopted one)."""
    record = json.loads((out / table / row / column / "cell.json").read_text())
    return Path(record.get("report") or out / table / row / column)


def _plot_success_k(result: dict[str, Any], path: Path) -> Path | None:
    """Table (c): success against K, one line per task, the paper's dashed beside."""
    from pfnets.viz import new_figure, save_figure

    fig = new_figure(figsize=(5.2, 3.6))
    ax = fig.add_subplot(1, 1, 1)
    rows = [r for r in result["rows"] if re.fullmatch(r"k\d+", r)]
    k = [int(r[1:]) for r in rows]
    drawn = 0
    for i, (task, title) in enumerate(result["columns"].items()):
        ours = [_value(result, r, task) for r in rows]
        points = [(kk, v) for kk, v in zip(k, ours, strict=True) if v is not None]
        colour = f"C{i}"
        if points:
            ax.plot(*zip(*points, strict=True), "o-", color=colour, label=f"ours, {title}")
            drawn += 1
        paper = [(kk, PAPER["c"][r][task]) for kk, r in zip(k, rows, strict=True)
                 if r in PAPER["c"]]  # fmt: skip
        ax.plot(*zip(*paper, strict=True), "x--", color=colour, alpha=0.6,
                label=f"paper, {title}")  # fmt: skip
    if not drawn:
        return None
    ax.set_xlabel("particles K")
    ax.set_ylabel("success (%)")
    ax.legend(fontsize=7)
    return save_figure(fig, path)


def _training_stages(model: str) -> list[dict[str, Any]]:
    """The training stages a model file records (its ``extra["stages"]``: each stage's
    trainer, parents and ``elapsed_s``; a one-stage model: its own ``elapsed_s``); none
    for a model without a file (a classical filter, Odometry-NF) or without a record."""
    path = _model_file(Method(model))
    if path is None or not path.exists():
        return []
    from pfnets.localization.model import load_model

    _, extra = load_model(path)
    stages = [dict(s) for s in extra.get("stages") or ()]
    if not stages and "elapsed_s" in extra:
        stages = [{"model": str(path), "elapsed_s": extra["elapsed_s"]}]
    return stages


def costs(results: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """What the tables cost on the machine that made them, from their JSON (``results``:
    table name -> :func:`run_table`'s result): per table, the seconds of its cells'
    evaluations (a cell adopted from an earlier report counts that report's seconds,
    once over all tables) and of training the models it evaluates
    (every training stage recorded in a model file, once over all tables, so the staged
    recipe's shared per-frame stages count once); the cells measured and still missing.
    Wall-clock seconds as recorded, on whatever else the machine ran then. Returns
    ``{"tables": {name: {...}}, "total": {...}}``, each with ``cells``, ``missing``,
    ``models`` (trained ones), ``evaluation_s``, ``training_s``."""
    reports: set[str] = set()
    stages: set[str] = set()
    trained: dict[str, list[dict[str, Any]]] = {}
    tables: dict[str, dict[str, Any]] = {}
    for name, result in results.items():
        row = {"cells": 0, "missing": 0, "models": 0, "evaluation_s": 0.0, "training_s": 0.0}
        models = set()
        for key, entry in result["cells"].items():
            if entry["value"] is None:
                row["missing"] += 1
                continue
            row["cells"] += 1
            models.add(entry["model"])
            report = entry.get("report") or f"{name}/{key}"
            if report not in reports:
                reports.add(report)
                row["evaluation_s"] += float(entry.get("seconds") or 0.0)
        for model in sorted(models):
            if model not in trained:
                trained[model] = _training_stages(model)
            row["models"] += bool(trained[model])
            for stage in trained[model]:
                ident = json.dumps(stage, sort_keys=True, default=str)
                if ident not in stages:
                    stages.add(ident)
                    row["training_s"] += float(stage.get("elapsed_s") or 0.0)
        tables[name] = row
    total = {k: sum(t[k] for t in tables.values())
             for k in ("cells", "missing", "evaluation_s", "training_s")}  # fmt: skip
    total["models"] = sum(bool(v) for v in trained.values())
    return {"tables": tables, "total": total}


def _cost_lines(cost: dict[str, Any]) -> list[str]:
    """The report's section on what the tables cost (:func:`costs`), in hours."""
    h = lambda s: f"{s / 3600:.1f}"  # noqa: E731
    lines = ["## What it cost", "",
             "Wall-clock hours on this 2-core CPU as recorded (most runs beside another "
             "job), from the cells' reports and the training stages in the model files "
             "(each counted once, a model's training in the first table that evaluates it; the "
             "beam model's tuning not included):", "",
             "| table | cells measured | cells missing | trained models | evaluation (h) "
             "| training (h) |", "|---|---|---|---|---|---|"]  # fmt: skip
    for name, t in [*cost["tables"].items(), ("all", cost["total"])]:
        lines.append(f"| {name} | {t['cells']} | {t['missing']} | {t['models']} | "
                     f"{h(t['evaluation_s'])} | {h(t['training_s'])} |")  # fmt: skip
    total = cost["total"]["evaluation_s"] + cost["total"]["training_s"]
    lines += ["", f"Made from nothing, the cells measured took {h(total)} h. "
              "`pfnets experiments all` on a clone with these records reuses every "
              "up-to-date cell and trains and evaluates only the missing ones "
              "(a baseline: at most 45 min of training, then its evaluations)."]  # fmt: skip
    return lines


def write_report(out: str | Path = "results/experiments", report: str | Path | None = None) -> Path:
    """``results/REPORT.md`` (``report``; for an ``out`` not named ``experiments``,
    ``out/REPORT.md``) from the tables' JSON under ``out``: every table,
    the plots (error against time step per method, success against K, each cell's
    example trajectory), and the paper's orderings checked (:func:`orderings`)."""
    out = Path(out)
    if report is None:
        # results/experiments -> results/REPORT.md; any other folder keeps its own.
        report = out.parent / "REPORT.md" if out.name == "experiments" else out / "REPORT.md"
    path = Path(report)
    results = {n: json.loads((out / f"{n}.json").read_text()) for n in table_names()
               if (out / f"{n}.json").exists()}  # fmt: skip
    figures = out / "figures"
    figures.mkdir(parents=True, exist_ok=True)
    rel = lambda p: Path(p).resolve().relative_to(path.parent.resolve())  # noqa: E731
    lines = ["# pfnets against the paper: tables (a)-(c) on gen5", "",
             "Written by `pfnets experiments` (docs/experiments.md) from "
             f"`{out}/*.json`; every figure here is a cell's `pfnets evaluate`.", ""]  # fmt: skip
    lines += ["## The paper's orderings", "", "| claim | on our houses | detail |",
              "|---|---|---|"]  # fmt: skip
    for o in orderings(results):
        lines.append(f"| {o['claim']} | {o['status']} ({o['measured']}/{o['pairs']}) | "
                     f"{o['detail'] or '-'} |")  # fmt: skip
    notes = out / "notes.md"
    if notes.exists():
        # The why, where it is known: written by people, kept beside the tables.
        lines += ["", f"Why, where known (`{rel(notes)}`):", "", notes.read_text().strip()]
    for name, result in results.items():
        table = builtin_table(name)
        body = table_markdown(table, result).splitlines()
        lines += ["", "#" + body[0], *body[1:]]
        if name in ("a", "b"):
            for column in result["columns"]:
                got = _plot_errors(result, out, column, figures / f"{name}-{column}-error.png")
                if got is not None:
                    lines += ["", f"![table ({name}) {column}: error per step]({rel(got)})"]
        if name == "c":
            got = _plot_success_k(result, figures / "c-success-k.png")
            if got is not None:
                lines += ["", f"![success against K]({rel(got)})"]
    lines += ["", *_cost_lines(costs(results))]
    lines += ["", "## Example trajectories", "",
              "Each cell's report draws its first trajectory (the same trajectory and "
              "initial particles for every method of a column):", ""]  # fmt: skip
    for name, result in results.items():
        for key, entry in result["cells"].items():
            if entry["value"] is None:
                continue
            row, column = key.split("/")
            examples = _report_dir(out, name, row, column) / "examples.png"
            if examples.exists():
                lines.append(f"- ({name}) {result['rows'][row]}, {result['columns'][column]}: "
                             f"[{rel(examples)}]({rel(examples)})")  # fmt: skip
    atomic_write_text(path, "\n".join(lines) + "\n")
    return path


def run_tables(
    table: str,
    data: str | Path,
    out: str | Path = "results/experiments",
    *,
    models: str | Path = "results/experiments/models",
    configs: str | Path = "configs",
    minutes: float = 45.0,
    log: Callable[[str], None] = print,
    **kwargs: Any,
) -> dict[str, Any]:
    """``pfnets experiments TABLE``: :func:`run_table` on the built-in table ``table``
    (``a``, ``b``, ``c``; ``all``: the three; ``report``: none), then :func:`write_report`.
    ``kwargs`` go to :func:`run_table`. Returns what each table's run did, the report's
    path and ``lines`` (a summary to print)."""
    names = {"all": table_names(), "report": ()}.get(table, (table,))
    summary: dict[str, Any] = {}
    lines = []
    for name in names:
        result = run_table(builtin_table(name, models, configs, minutes), data, out, log=log,
                           **kwargs)  # fmt: skip
        summary[name] = result["run"]
        done = ", ".join(f"{len(v)} {k}" for k, v in result["run"].items())
        lines.append(f"table ({name}): {Path(out) / name}.md; this run: {done}")
    report = write_report(out)
    lines.append(f"report: {report}")
    return {**summary, "report": str(report), "lines": lines}
