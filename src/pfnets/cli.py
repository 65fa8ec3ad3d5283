"""The ``pfnets`` command: a thin layer over functions a user can import.

Every subcommand parses its flags, calls one library function and prints its result
(``--json`` for machines). A flag stands for a config field or a function parameter of
the same name (its ``dest``) and defaults to "not given": the library's default applies,
and help shows it, read from the library (:mod:`pfnets.cli_flags`). Bad input ends with
one line, ``pfnets CMD: error: ...`` naming the flag, file or key, and exit status 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import pfnets
from pfnets import cli_flags as flags
from pfnets.errors import ConfigError

__all__ = ["main", "build_parser"]


class _Parser(argparse.ArgumentParser):
    """Argument errors as one line naming the flag (no usage dump), exit status 2. Each
    parser records its flags (``dest`` -> flag) and puts them and its name into the
    namespace it parses: :func:`main` names the flag of a value a library error names."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self.flags: dict[str, str] = {}  # before super(): it adds --help
        super().__init__(*args, **kwargs)
        self.set_defaults(command_prog=self.prog, command_flags=self.flags)

    def add_argument(self, *args: Any, **kwargs: Any) -> argparse.Action:
        action = super().add_argument(*args, **kwargs)
        if action.option_strings:
            self.flags[action.dest] = action.option_strings[0]
        return action

    # argparse types error() as NoReturn; exit() never returns either, the stub says None.
    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message}\n")


def _option(
    parser: argparse.ArgumentParser,
    flag: str,
    help: str,
    shown: Any = None,
    names: flags.Owned | None = None,
    **kwargs: Any,
) -> argparse.Action:
    """A flag, "not given" (None) unless ``kwargs`` say otherwise. Its help says ``shown``
    (its default: a :class:`~pfnets.cli_flags.Shown` or ``"%(default)s"``) where it says
    `` {default}``, else at its end; with ``names``, the values it takes (both are read
    when help is shown)."""
    if names is not None:
        kwargs.update(choices=names, metavar=flag.lstrip("-").upper().replace("-", "_"))
        help += "; one of %(choices)s"
    text = shown if isinstance(shown, str) else "%(shown)s"  # a Shown: read when help is shown
    said = "" if shown is None else f" (default {text})"
    help = help.replace(" {default}", said) if "{default}" in help else help + said
    action = parser.add_argument(flag, help=help, **kwargs)
    action.shown = shown  # type: ignore[attr-defined]  # argparse reads %(shown)s from it
    return action


def _model_flag(parser: argparse.ArgumentParser, what: str, shipped: flags.Owned,
                built: flags.Owned | None = None, **kwargs: Any) -> None:  # fmt: skip
    """``--model``: ``what`` it takes (``%(built)s``: the kinds used as built it takes),
    then the ``shipped`` models it takes."""
    action = _option(parser, "--model", f"{what} {{default}}; shipped: %(shipped)s", **kwargs)
    action.shipped, action.built = shipped, built  # type: ignore[attr-defined]


def _common(parser: argparse.ArgumentParser, overrides: str = "", json: str = "one line of "
            "JSON", quiet: bool = True) -> None:  # fmt: skip
    """``--json``, ``--quiet`` (with ``quiet``) and the ``key=value`` items (with help)."""
    parser.add_argument("--json", action="store_true", help=json)
    if quiet:
        parser.add_argument("--quiet", action="store_true", help="no progress bar")
    if overrides:
        parser.add_argument("overrides", nargs="*", metavar="key=value", help=overrides)


def _given(args: argparse.Namespace, *names: str) -> dict[str, Any]:
    """The flags among ``names`` that were given, by name (a flag not given, None, leaves
    the library's default), ``off`` as None and lists as tuples."""
    given = {k: v for k, v in vars(args).items() if k in names and v is not None}
    return {k: None if v is flags.OFF else tuple(v) if isinstance(v, list) else v
            for k, v in given.items()}  # fmt: skip


def _with_flag(message: str, flag_of: Mapping[str, str]) -> str:
    """The first line of a library error, the field names it begins with (``particles:``,
    ``sigma_t, sigma_r_deg:``) replaced by the command's flags of those names."""
    first = (message.splitlines() or [""])[0].removeprefix("config: ")
    names, sep, rest = first.partition(": ")
    fields = names.split(", ")
    if not sep or not any(f in flag_of for f in fields):
        return first
    return f"argument {', '.join(flag_of.get(f, f) for f in fields)}: {rest}"


# ------------------------------------------------------------------------ the commands


def _cmd_data_generate(args: argparse.Namespace) -> int:
    from pfnets.config import apply_overrides
    from pfnets.data.config import preset
    from pfnets.data.generate import generate_dataset

    config = apply_overrides(preset(args.preset), args.overrides)
    given = _given(args, "seed", "workers", "shard")
    summary = generate_dataset(args.out, config, **given, progress=not args.quiet)
    summary["preset"] = args.preset
    if args.json:
        print(json.dumps(summary))
    else:
        print(
            f"wrote {summary['units']} house files ({summary['skipped']} already complete), "
            f"{summary['steps']} steps in {summary['seconds']:.1f} s: "
            f"{summary['steps_per_s']:.0f} steps/s, {summary['bytes_per_step']:.0f} bytes/step"
        )
    return 0


def _cmd_data_stats(args: argparse.Namespace) -> int:
    from pfnets.data.stats import dataset_stats, stats_markdown

    stats = dataset_stats(args.dir)
    print(json.dumps(stats) if args.json else stats_markdown(stats))
    return 0


def _cmd_data_show(args: argparse.Namespace) -> int:
    from pfnets.data.dataset import TrajectoryDataset
    from pfnets.viz import show_trajectory_item

    probe = TrajectoryDataset(args.dir, args.split, sensors=(), room_ids=True, generation=None)
    if not 0 <= args.index < len(probe):
        raise ConfigError(
            f"index: expected 0..{len(probe) - 1} for split {args.split}, got {args.index}"
        )
    h = probe.houses_of_items()[args.index]
    sensors = tuple(probe.attrs(h)["sensors"])
    ds = TrajectoryDataset(args.dir, args.split, sensors=sensors, room_ids=True, generation=None)
    title = f"{args.split} trajectory {args.index} ({ds.files[h].name})"
    print(show_trajectory_item(ds[args.index], ds.plan(h), args.out, title=title))
    return 0


def _cmd_train(args: argparse.Namespace) -> int:
    from pfnets.config import apply_overrides, load_yaml
    from pfnets.training import config_kind, trainer_for

    # The config's kind picks the trainer (pfnets.training's registry); all take the same
    # flags and overrides.
    kind = config_kind(args.config, args.out if args.resume else None, args.overrides)
    config_class, run = trainer_for(kind)
    config = load_yaml(config_class, args.config) if args.config else config_class()
    data = [f"data={args.data}"] if args.data else []
    config = apply_overrides(config, [*args.overrides, *data])
    summary = run(config, args.out, resume=args.resume, progress=not args.quiet,
                  resume_overrides=tuple(args.overrides) if args.resume else ())  # fmt: skip
    print(
        json.dumps(summary)
        if args.json
        else f"trained to epoch {summary['epoch']} ({summary['global_step']} steps, "
        f"{summary['elapsed_s']:.0f} s); model: {args.out}/model.pt"
    )
    return 0


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from pfnets.evaluate import EvalConfig, eval_config_from, evaluate, metrics_markdown
    from pfnets.localization import ClassicalConfig, open_model

    eval_items, model_items = flags.split_overrides(args.overrides, EvalConfig, ClassicalConfig)
    given = _given(args, *flags.fields_of(EvalConfig))
    config = eval_config_from(given.pop("task", None), eval_items, **given)
    model = args.model
    if model in flags.SCAN_FILTERS:
        model = open_model(model, items=model_items, **_given(args, "sensor"))
    elif args.sensor or model_items:
        raise ConfigError(
            f"--sensor and key=value settings are for the classical models "
            f"{list(flags.SCAN_FILTERS)} (ClassicalConfig keys); a trained model reads the "
            f"sensor it was trained on"
        )
    out = args.out or flags.writable_output(f"runs/eval-{config.task}", directory=True)
    metrics = evaluate(model, args.data, config, out=out, progress=not args.quiet)
    print(json.dumps(metrics) if args.json else metrics_markdown(metrics) + f"\nreport: {out}")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from pfnets.demo import demo_lines, run_demo

    if args.out is None:  # the library's folder, checked as a given --out is
        flags.writable_output(str(flags.default_of(run_demo, "out")), directory=True)
    print("\n".join(demo_lines(run_demo(**_given(args, "out", "seed", "model", "particles")))))
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from pfnets.bench import run_bench, stage_lines

    result = run_bench(quick=args.quick, only=args.only, profile=args.profile)
    if stage_lines(result) and not args.json:
        print("\n".join(stage_lines(result)), file=sys.stderr)
    print(json.dumps(result, indent=None if args.json else 1))
    return 0


def _cmd_experiments(args: argparse.Namespace) -> int:
    from pfnets.experiments import run_tables

    summary = run_tables(args.table, args.data, args.out, rows=args.row, columns=args.column,
                         progress=not args.quiet, log=lambda line: print(line, file=sys.stderr),
                         **_given(args, "runs", "split", "train", "max_trajectories", "models",
                                  "configs", "minutes"))  # fmt: skip
    print(json.dumps(summary) if args.json else "\n".join(summary.pop("lines")))
    return 0


def _cmd_models(args: argparse.Namespace) -> int:
    from pfnets.shipped import shipped_summary, shipped_table

    print(json.dumps(shipped_summary()) if args.json else "\n".join(shipped_table()))
    return 0


def _cmd_map_build(args: argparse.Namespace) -> int:
    from pfnets.io import read_carmen, write_ros_map
    from pfnets.robot.log_mapping import MappingConfig, build_map, scan_indices

    config = MappingConfig(**_given(args, *flags.fields_of(MappingConfig)))
    log = read_carmen(args.log, skip_bad_lines=args.skip_bad_lines)
    grid = build_map(log, config)
    image = write_ros_map(grid, args.out, **_given(args, "image_format"))
    h, w = grid.shape
    summary = {
        "map": args.out, "image": str(image), "width": w, "height": h,
        "resolution": grid.resolution, "origin": list(grid.origin), "scans": config.scans,
        "scans_used": len(scan_indices(len(log.scans), config.scans)),
        "skipped_lines": log.skipped_lines,
    }  # fmt: skip
    if args.json:
        print(json.dumps(summary))
    else:
        skipped = f" ({log.skipped_lines} bad lines skipped)" if log.skipped_lines else ""
        print(
            f"wrote {args.out} and {image}: {w} x {h} pixels at {grid.resolution} m, from "
            f"the {summary['scans_used']} {config.scans} scans of {args.log}{skipped}"
        )
    return 0


def _cmd_finetune(args: argparse.Namespace) -> int:
    from pfnets.io import read_carmen, read_ros_map
    from pfnets.localization import save_model
    from pfnets.robot.log_finetune import FinetuneConfig, finetune_log, write_card
    from pfnets.robot.log_localization import LocalizeConfig
    from pfnets.robot.report import finetune_lines

    config = FinetuneConfig(**_given(args, *flags.fields_of(FinetuneConfig)))
    localize = LocalizeConfig(**_given(args, "sectors", "seed"))
    grid = read_ros_map(args.map)
    log = read_carmen(args.log, skip_bad_lines=args.skip_bad_lines)
    model, record = finetune_log(args.model, log, grid, config, localize,
                                 **_given(args, "scales"), progress=not args.quiet)  # fmt: skip
    Path(args.out).mkdir(parents=True, exist_ok=True)
    path = save_model(Path(args.out) / "model.pt", model, {"finetune": record})
    card = write_card(Path(args.out) / "README.md", record)
    if args.json:
        print(json.dumps({"model": str(path), "card": str(card)} | record))
        return 0
    print("\n".join(finetune_lines(record, len(log.scans), path, card)))
    print(f"score it on the rest: pfnets localize --model {path} --map {args.map} --log {args.log}")
    return 0


def _cmd_localize(args: argparse.Namespace) -> int:
    from pfnets.io import read_carmen, read_ros_map
    from pfnets.localization import ClassicalConfig
    from pfnets.robot.log_localization import LocalizeConfig, localize_log, write_outputs
    from pfnets.robot.report import localize_lines, localize_summary

    # --recovery: AMCL's random-particle injection at ClassicalConfig's rates.
    rates = tuple(flags.default_of(ClassicalConfig, k) for k in ("alpha_slow", "alpha_fast"))
    recovery: dict[str, Any] = {"recovery": rates} if args.amcl_recovery else {}
    config = LocalizeConfig(**_given(args, *flags.fields_of(LocalizeConfig)), **recovery)
    grid = read_ros_map(args.map)
    log = read_carmen(args.log, skip_bad_lines=args.skip_bad_lines)
    result = localize_log(log, grid, config, progress=not args.quiet)
    scored_from = result.metrics["config"]["score_from"]
    if config.score_from is None and scored_from:  # on stderr with --json: one JSON line
        print(f"{config.model} was fine-tuned on this log's first {scored_from} scans: "
              f"scoring from scan {scored_from} on",
              file=sys.stderr if args.json else sys.stdout)  # fmt: skip
    paths = write_outputs(result, grid, args.out)
    if args.json:
        print(json.dumps(localize_summary(result.metrics, paths)))
    else:
        print("\n".join(localize_lines(result.metrics, config, paths)))
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    from pfnets.export import export_main

    summary = export_main(args.model, args.out, format=args.format, check=args.check)
    if args.json:
        print(json.dumps(summary))
        return 0
    fmt = {"torchscript": "TorchScript", "onnx": "ONNX (per-step graph)"}[summary["format"]]
    print(
        f"wrote {summary['path']}: the {summary['variant']} {summary['sensor']} PF-net's "
        f"observation model, {fmt} (metadata: {summary['metadata']})"
    )
    for particles, diff in summary.get("max_abs_diff", {}).items():
        print(f"check at K = {particles}: max |log-likelihood - eager| = {diff:.2g}")
    return 0


# ------------------------------------------------------------------------- the parser


def _add_data(sub: Any) -> None:
    """The ``data`` subcommands: generate, stats, show."""
    data = sub.add_parser("data", help="generate, summarize and draw trajectory datasets")
    dsub = data.add_subparsers(dest="data_command", required=True)

    gen = dsub.add_parser("generate", help="generate a dataset (train / valid / test splits)")
    _option(gen, "--preset", "the dataset's sizes", names=flags.PRESETS, required=True)
    _option(gen, "--out", "dataset directory", type=flags.output(directory=True), required=True)
    _option(gen, "--seed", "the dataset's seed", flags.GENERATE("seed"), type=flags.integer(0))
    _option(gen, "--workers", "processes", flags.GENERATE("workers"), type=flags.integer(1))
    _option(gen, "--shard", "I/N: make only units I, I+N, I+2N, ...",
            flags.GENERATE("shard", "/"), type=flags.shard)  # fmt: skip
    _common(gen, "config overrides, e.g. train.houses=10 sensor.render_size=112",
            "end with a JSON summary")  # fmt: skip
    gen.set_defaults(func=_cmd_data_generate)

    stats = dsub.add_parser(
        "stats", help="houses, rooms, trajectories, steps, areas, turns, near-wall frames per split"
    )
    stats.add_argument("dir", help="dataset directory")
    _common(stats, json="JSON instead of a Markdown table", quiet=False)
    stats.set_defaults(func=_cmd_data_stats)

    show = dsub.add_parser("show", help="draw a house, a trajectory and its sensor frames")
    show.add_argument("dir", help="dataset directory")
    _option(show, "--out", "PNG file", type=flags.output(directory=False), required=True)
    _option(show, "--split", "the split", "%(default)s", names=flags.SPLITS, default="train")
    _option(show, "--index", "the trajectory's index in the split", "%(default)s",
            type=flags.integer(0), default=0)  # fmt: skip
    show.set_defaults(func=_cmd_data_show)


def _add_train_and_evaluate(sub: Any) -> None:
    """The ``train`` and ``evaluate`` subcommands."""
    tr = sub.add_parser("train", help="train a model (PF-net end to end by default)")
    _option(tr, "--config", "YAML file of training config values (see configs/)",
            "none: the trainer's own")  # fmt: skip
    _option(tr, "--data", "dataset directory", "the config's data")
    _option(tr, "--out", "run directory (checkpoints, logs)", "%(default)s",
            type=flags.output(directory=True), default="runs/train")  # fmt: skip
    tr.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt")
    _common(tr, "config overrides, e.g. epochs=2 model.sensor=depth batch_size=8",
            "end with a JSON summary")  # fmt: skip
    tr.set_defaults(func=_cmd_train)

    ev = sub.add_parser(
        "evaluate", help="evaluate a model and Odometry-NF (paper's protocol)",
        description="The flags from --task to --device are aliases of EvalConfig keys, "
        "--sensor of ClassicalConfig's sensor; key=value sets any EvalConfig key (after the "
        "flags) and, for a classical filter, any ClassicalConfig key.",
    )  # fmt: skip
    _model_flag(ev, "a model file, a shipped name, or a model used as built: %(built)s",
                flags.SHIPPED_MODELS, flags.BUILT_KINDS, required=True)  # fmt: skip
    _option(ev, "--sensor", "the scan a classical filter reads", flags.CLASSICAL("sensor"))
    _option(ev, "--data", "dataset directory", required=True)
    _option(ev, "--task", "the task", "none: task= names it", names=flags.TASKS)
    _option(ev, "--particles", "K", flags.per_task("particles"), type=flags.integer(1))
    _option(ev, "--steps", "steps per trajectory (at most its length)", flags.per_task("steps"),
            type=flags.integer(1))  # fmt: skip
    _option(ev, "--max-trajectories", "evaluate N trajectories evenly spread over the split",
            "all", type=flags.integer(1))  # fmt: skip
    _option(ev, "--batch-size", "trajectories filtered at once", flags.EVAL("batch_size"),
            type=flags.integer(1))  # fmt: skip
    _option(ev, "--resample", "systematic resampling every step", flags.per_task("resample"),
            action=argparse.BooleanOptionalAction)  # fmt: skip
    _option(ev, "--sigma-t", "transition noise on x, y, metres", flags.per_task("sigma_t"),
            type=flags.number(">= 0"))  # fmt: skip
    _option(ev, "--sigma-r-deg", "transition noise on the heading, degrees",
            flags.per_task("sigma_r_deg"), type=flags.number(">= 0"))  # fmt: skip
    _option(ev, "--split", "the split", flags.EVAL("split"), names=flags.SPLITS)
    _option(ev, "--seed", "seeds the initial beliefs and the filter", flags.EVAL("seed"),
            type=flags.integer(0))  # fmt: skip
    _option(ev, "--device", "where the filter runs", flags.EVAL("device"), names=flags.DEVICES)
    _option(ev, "--out", "report directory", "runs/eval-TASK", type=flags.output(directory=True))
    _common(ev, "EvalConfig keys (e.g. particles=500 max_trajectories=20) and, for a "
            "classical filter, ClassicalConfig keys (e.g. sigma_hit=0.1 combine=amcl)",
            "print the metrics as JSON")  # fmt: skip
    ev.set_defaults(func=_cmd_evaluate)


def _add_demo_bench_models(sub: Any) -> None:
    """The ``demo``, ``bench`` and ``models`` subcommands."""
    demo = sub.add_parser(
        "demo", help="a shipped model localizing a robot in a house generated on the spot"
    )
    _option(demo, "--out", "output directory", flags.DEMO("out"),
            type=flags.output(directory=True))  # fmt: skip
    _option(demo, "--seed", "the house's and the filter's seed", flags.DEMO("seed"),
            type=flags.integer(0))  # fmt: skip
    _model_flag(demo, "a model file or a shipped name", flags.SHIPPED_MODELS,
                shown=flags.DEMO("model"))  # fmt: skip
    _option(demo, "--particles", "K", flags.DEMO("particles"), type=flags.integer(1))
    demo.set_defaults(func=_cmd_demo)

    from pfnets.bench import BENCHMARKS

    bench = sub.add_parser("bench", help="benchmarks of this machine (timings, not tests)")
    bench.add_argument("--json", action="store_true", help="one line of JSON")
    bench.add_argument("--quick", action="store_true", help="fewer repetitions")
    bench.add_argument("--profile", action="store_true",
                       help="also time each stage of the generation benchmark (in the JSON as "
                       "generation.stages; a table on stderr without --json)")  # fmt: skip
    _option(bench, "--only", "run only these benchmarks (repeatable)", "all", action="append",
            choices=BENCHMARKS)  # fmt: skip
    bench.set_defaults(func=_cmd_bench)

    models = sub.add_parser("models", help="the shipped models: kind, sensor, generation, "
                            "figures from their model cards")  # fmt: skip
    _common(models, json="JSON instead of a table", quiet=False)
    models.set_defaults(func=_cmd_models)


def _add_experiments(sub: Any) -> None:  # the ``experiments`` subcommand
    exp = sub.add_parser("experiments", help="the paper's tables (a) tracking, (b) one room, "
                         "(c) success against K: train what is missing, evaluate, write "
                         "results/experiments/TABLE.{json,md}; resumable")  # fmt: skip
    exp.add_argument("table", choices=["a", "b", "c", "all", "report"],
                     help="a table, all three, or only results/REPORT.md")  # fmt: skip
    folder = flags.output(directory=True)
    for flag, what, default, kind in (
        ("--data", "dataset directory", "data/small", None),
        ("--out", "results directory", "results/experiments", folder),
        ("--runs", "training runs (checkpoints) of the baselines", "runs/experiments", folder),
        ("--models", "the baselines' model files", "results/experiments/models", None),
        ("--configs", "the folder of experiments/*.yaml recipes", "configs", None),
        ("--minutes", "training budget per baseline model", 45.0, flags.number("> 0")),
    ):
        typed: dict[str, Any] = {"type": kind} if kind else {}
        _option(exp, flag, what, "%(default)s", default=default, **typed)
    _option(exp, "--split", "the split", "%(default)s", names=flags.SPLITS, default="test")
    _option(exp, "--max-trajectories", "per cell, evenly spread", "all", type=flags.integer(1))
    for flag, what in (("--row", "rows (e.g. hf-staged)"), ("--column", "columns (e.g. lidar_w)")):
        _option(exp, flag, f"only these {what}, repeatable", "all", action="append")
    exp.add_argument("--no-train", dest="train", action="store_false", help="only existing models")
    _common(exp, json="a JSON summary of what was run", quiet=True)
    exp.set_defaults(func=_cmd_experiments)


def _add_log_run(sub: Any, name: str, help: str, out: str) -> argparse.ArgumentParser:
    """A command over a ROS map and a CARMEN log that writes into ``out`` (its default)."""
    parser: argparse.ArgumentParser = sub.add_parser(name, help=help)
    _option(parser, "--map", "a ROS map_server YAML", required=True)
    _option(parser, "--log", "a CARMEN log (plain or .gz)", required=True)
    _option(parser, "--out", "output directory", "%(default)s",
            type=flags.output(directory=True), default=out)  # fmt: skip
    parser.add_argument("--skip-bad-lines", action="store_true",
                        help="skip (and count) malformed log lines instead of failing")  # fmt: skip
    return parser


def _add_map(sub: Any) -> None:
    """The ``map build`` subcommand."""
    mp = sub.add_parser("map", help="occupancy maps (ROS map_server format) from robot logs")
    msub = mp.add_subparsers(dest="map_command", required=True)
    build = msub.add_parser("build", help="map a CARMEN log's scans at their (corrected) poses")
    _option(build, "--log", "a CARMEN log (plain or .gz)", required=True)
    _option(build, "--out", "the map's YAML file (the image goes beside)",
            type=flags.output(directory=False), required=True)  # fmt: skip
    _option(build, "--resolution", "metres per pixel", flags.resolutions(),
            type=flags.number("> 0"))  # fmt: skip
    _option(build, "--scans", "the scans mapped (even: the odd ones stay unseen for scoring "
            "`pfnets localize`)", flags.MAPPING("scans"),
            choices=("even", "odd", "all"))  # fmt: skip
    _option(build, "--image-format", "the image beside the YAML",
            flags.WRITE_MAP("image_format"), choices=("pgm", "png"))  # fmt: skip
    build.add_argument("--skip-bad-lines", action="store_true",
                       help="skip (and count) malformed log lines instead of failing")  # fmt: skip
    _common(build, quiet=False)
    build.set_defaults(func=_cmd_map_build)


def _add_localize(sub: Any) -> None:
    """The ``localize`` subcommand."""
    loc = _add_log_run(sub, "localize", "run a filter over a CARMEN log on a ROS map",
                       "runs/localize")  # fmt: skip
    _model_flag(loc, "a laser filter (%(built)s), a LIDAR model file or shipped name",
                flags.LASER_MODELS, flags.SCAN_FILTERS, shown=flags.LOCALIZE("model"))  # fmt: skip
    _option(loc, "--init", "tracking: around the first scan's pose; global: uniform",
            flags.LOCALIZE("init"), choices=("tracking", "global"))  # fmt: skip
    _option(loc, "--particles", "K", flags.localize_particles(), type=flags.integer(1))
    _option(loc, "--beams", "use about this many beams of each scan", flags.LOCALIZE("beams"),
            type=flags.integer(1))  # fmt: skip
    _option(loc, "--sigma-hit", "metres", flags.by_init("hit_sigma"), type=flags.number("> 0"))
    _option(loc, "--keep-on-map", "metres: particles farther from the map's free space get "
            "zero weight (off: no such rule)", flags.LOCALIZE("keep_on_map"),
            type=flags.off_or(flags.number(">= 0")))  # fmt: skip
    _option(loc, "--motion-outliers", "share of particles per scan that allow for gross "
            "odometry errors (0: none)", flags.LOCALIZE("motion_outliers"),
            type=flags.share)  # fmt: skip
    _option(loc, "--relocalize", "DROP,SCANS: the likelihood field localizes globally afresh "
            "after SCANS scans in a row DROP below its running log evidence (a kidnap; off)",
            flags.LOCALIZE("relocalize"), type=flags.off_or(flags.drop_scans))  # fmt: skip
    recovery = loc.add_argument("--recovery", dest="amcl_recovery", action="store_true",
                                help="AMCL's random-particle injection at ClassicalConfig's "
                                "alpha_slow, alpha_fast (%(rates)s)")  # fmt: skip
    recovery.rates = flags.recovery_rates()  # type: ignore[attr-defined]
    _option(loc, "--sectors", "a learned LIDAR model's views of the scan: auto (the fewest of "
            "its field of view that tile the scan's), ahead, or heading offsets in degrees, "
            "e.g. 60,0,-60", "auto", type=flags.views)  # fmt: skip
    _option(
        loc, "--score-from", "score from this scan on", flags.score_start(), type=flags.integer(0)
    )
    _option(loc, "--seed", "seeds every draw", flags.LOCALIZE("seed"), type=flags.integer(0))
    _common(loc, "classical model settings, e.g. z_rand=0.1")
    loc.set_defaults(func=_cmd_localize)


def _add_finetune_and_export(sub: Any) -> None:
    """The ``finetune`` and ``export`` subcommands."""
    ft = _add_log_run(sub, "finetune", "fine-tune a LIDAR PF-net on the first part of a "
                      "CARMEN log with corrected poses", "runs/finetune")  # fmt: skip
    _model_flag(ft, "a LIDAR PF-net file or shipped name", flags.LASER_MODELS,
                shown="%(default)s", default="staged-lidar-w")  # fmt: skip
    _option(ft, "--train-share", "the first share of the scans trained on; `pfnets localize` "
            "scores the rest", flags.FINETUNE("train_share"), type=flags.number())  # fmt: skip
    _option(ft, "--steps", "optimizer steps", flags.FINETUNE("steps"), type=flags.integer(1))
    _option(ft, "--sectors", "the views trained and read, as `pfnets localize --sectors`",
            "auto", type=flags.views)  # fmt: skip
    _option(ft, "--scales", "observation_scale candidates, chosen on the trained scans",
            flags.FINETUNE_LOG("scales"), type=flags.numbers)  # fmt: skip
    _option(ft, "--seed", "seeds the batches and the candidates", flags.FINETUNE("seed"),
            type=flags.integer(0))  # fmt: skip
    _common(ft)
    ft.set_defaults(func=_cmd_finetune)

    ex = sub.add_parser("export", help="export a model's observation model to TorchScript or ONNX")
    _model_flag(ex, "a PF-net model file (camera or depth sensor) or shipped name",
                flags.EXPORTABLE_MODELS, required=True)  # fmt: skip
    _option(ex, "--out", "the file to write (FILE.pt or FILE.onnx)",
            type=flags.output(directory=False), required=True)  # fmt: skip
    _option(ex, "--format", "a contradicting --out suffix is refused",
            "from the --out suffix: .pt, .onnx", choices=["torchscript", "onnx"])  # fmt: skip
    ex.add_argument("--check", action="store_true", help="compare the file with the eager model")
    _common(ex, quiet=False)
    ex.set_defaults(func=_cmd_export)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``pfnets`` command."""
    parser = _Parser(
        prog="pfnets",
        description="Particle Filter Networks: simulated houses, training, evaluation, real logs.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {pfnets.__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    for add in (_add_data, _add_train_and_evaluate, _add_demo_bench_models, _add_experiments,
                _add_map, _add_localize, _add_finetune_and_export):  # fmt: skip
        add(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``pfnets`` console script."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except ValueError as e:  # pfnets' errors (PfnetsError) and bad values from libraries
        message = _with_flag(str(e), args.command_flags)
    except OSError as e:  # a file that could not be read or written, named by the error
        message = (f"{e.filename}: " if e.filename else "") + str(e.strerror or e)
    except KeyboardInterrupt:
        print("pfnets: interrupted", file=sys.stderr)
        return 130
    print(f"{args.command_prog}: error: {message}", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
