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
from collections.abc import Sequence
from typing import Any

import pfnets
from pfnets import cli_flags as flags
from pfnets.cli_base import Parser, common, given, model_flag, option, with_flag
from pfnets.cli_robot import add_finetune, add_localize, add_map
from pfnets.errors import ConfigError

__all__ = ["main", "build_parser"]


# ------------------------------------------------------------------------ the commands


def _cmd_data_generate(args: argparse.Namespace) -> int:
    from pfnets.config import apply_overrides
    from pfnets.data.config import preset
    from pfnets.data.generate import generate_dataset

    config = apply_overrides(preset(args.preset), args.overrides)
    chosen = given(args, "seed", "workers", "shard")
    summary = generate_dataset(args.out, config, **chosen, progress=not args.quiet)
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
    chosen = given(args, *flags.fields_of(EvalConfig))
    config = eval_config_from(chosen.pop("task", None), eval_items, **chosen)
    model = args.model
    if model in flags.SCAN_FILTERS:
        model = open_model(model, items=model_items, **given(args, "sensor"))
    elif args.sensor or model_items:
        raise ConfigError(
            f"--sensor and key=value settings are for the classical models "
            f"{list(flags.SCAN_FILTERS)} (ClassicalConfig keys); a trained model reads the "
            f"sensor it was trained on"
        )
    out = args.out or flags.writable_output(f"runs/eval-{config.task}", directory=True)
    metrics = evaluate(model, args.data, config, out=out, progress=not args.quiet,
                       workers=args.workers or 1)  # fmt: skip
    print(json.dumps(metrics) if args.json else metrics_markdown(metrics) + f"\nreport: {out}")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from pfnets.demo import demo_lines, run_demo

    if args.out is None:  # the library's folder, checked as a given --out is
        flags.writable_output(str(flags.default_of(run_demo, "out")), directory=True)
    print("\n".join(demo_lines(run_demo(**given(args, "out", "seed", "model", "particles")))))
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
                         **given(args, "runs", "split", "train", "max_trajectories", "models",
                                  "configs", "minutes", "workers"))  # fmt: skip
    print(json.dumps(summary) if args.json else "\n".join(summary.pop("lines")))
    return 0


def _cmd_models(args: argparse.Namespace) -> int:
    from pfnets.shipped import shipped_summary, shipped_table

    print(json.dumps(shipped_summary()) if args.json else "\n".join(shipped_table()))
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
    option(gen, "--preset", "the dataset's sizes", names=flags.PRESETS, required=True)
    option(gen, "--out", "dataset directory", type=flags.output(directory=True), required=True)
    option(gen, "--seed", "the dataset's seed", flags.GENERATE("seed"), type=flags.integer(0))
    option(gen, "--workers", "processes", flags.GENERATE("workers"), type=flags.integer(1))
    option(gen, "--shard", "I/N: make only units I, I+N, I+2N, ...",
            flags.GENERATE("shard", "/"), type=flags.shard)  # fmt: skip
    common(gen, "config overrides, e.g. train.houses=10 sensor.render_size=112",
            "end with a JSON summary")  # fmt: skip
    gen.set_defaults(func=_cmd_data_generate)

    stats = dsub.add_parser(
        "stats", help="houses, rooms, trajectories, steps, areas, turns, near-wall frames per split"
    )
    stats.add_argument("dir", help="dataset directory")
    common(stats, json="JSON instead of a Markdown table", quiet=False)
    stats.set_defaults(func=_cmd_data_stats)

    show = dsub.add_parser("show", help="draw a house, a trajectory and its sensor frames")
    show.add_argument("dir", help="dataset directory")
    option(show, "--out", "PNG file", type=flags.output(directory=False), required=True)
    option(show, "--split", "the split", "%(default)s", names=flags.SPLITS, default="train")
    option(show, "--index", "the trajectory's index in the split", "%(default)s",
            type=flags.integer(0), default=0)  # fmt: skip
    show.set_defaults(func=_cmd_data_show)


def _add_train_and_evaluate(sub: Any) -> None:
    """The ``train`` and ``evaluate`` subcommands."""
    tr = sub.add_parser("train", help="train a model (PF-net end to end by default)")
    option(tr, "--config", "YAML file of training config values (see configs/)",
            "none: the trainer's own")  # fmt: skip
    option(tr, "--data", "dataset directory", "the config's data")
    option(tr, "--out", "run directory (checkpoints, logs)", "%(default)s",
            type=flags.output(directory=True), default="runs/train")  # fmt: skip
    tr.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt")
    common(tr, "config overrides, e.g. epochs=2 model.sensor=depth batch_size=8",
            "end with a JSON summary")  # fmt: skip
    tr.set_defaults(func=_cmd_train)

    ev = sub.add_parser(
        "evaluate", help="evaluate a model and Odometry-NF (paper's protocol)",
        description="The flags from --task to --device are aliases of EvalConfig keys, "
        "--sensor of ClassicalConfig's sensor; key=value sets any EvalConfig key (after the "
        "flags) and, for a classical filter, any ClassicalConfig key.",
    )  # fmt: skip
    model_flag(ev, "a model file, a shipped name, or a model used as built: %(built)s",
                flags.SHIPPED_MODELS, flags.BUILT_KINDS, required=True)  # fmt: skip
    option(ev, "--sensor", "the scan a classical filter reads", flags.CLASSICAL("sensor"))
    option(ev, "--data", "dataset directory", required=True)
    option(ev, "--task", "the task", "none: task= names it", names=flags.TASKS)
    option(ev, "--particles", "K", flags.per_task("particles"), type=flags.integer(1))
    option(ev, "--steps", "steps per trajectory (at most its length)", flags.per_task("steps"),
            type=flags.integer(1))  # fmt: skip
    option(ev, "--max-trajectories", "evaluate N trajectories evenly spread over the split",
            "all", type=flags.integer(1))  # fmt: skip
    option(ev, "--batch-size", "trajectories filtered at once", flags.EVAL("batch_size"),
            type=flags.integer(1))  # fmt: skip
    option(ev, "--resample", "systematic resampling every step", flags.per_task("resample"),
            action=argparse.BooleanOptionalAction)  # fmt: skip
    option(ev, "--sigma-t", "transition noise on x, y, metres", flags.per_task("sigma_t"),
            type=flags.number(">= 0"))  # fmt: skip
    option(ev, "--sigma-r-deg", "transition noise on the heading, degrees",
            flags.per_task("sigma_r_deg"), type=flags.number(">= 0"))  # fmt: skip
    option(ev, "--split", "the split", flags.EVAL("split"), names=flags.SPLITS)
    option(ev, "--seed", "seeds the initial beliefs and the filter", flags.EVAL("seed"),
            type=flags.integer(0))  # fmt: skip
    option(ev, "--device", "where the filter runs", flags.EVAL("device"), names=flags.DEVICES)
    option(ev, "--workers", "processes of one thread each that filter the batches (CPU; "
            "one thread's numbers)", "1", type=flags.integer(1))  # fmt: skip
    option(ev, "--out", "report directory", "runs/eval-TASK", type=flags.output(directory=True))
    common(ev, "EvalConfig keys (e.g. particles=500 max_trajectories=20) and, for a "
            "classical filter, ClassicalConfig keys (e.g. sigma_hit=0.1 combine=amcl)",
            "print the metrics as JSON")  # fmt: skip
    ev.set_defaults(func=_cmd_evaluate)


def _add_demo_bench_models(sub: Any) -> None:
    """The ``demo``, ``bench`` and ``models`` subcommands."""
    demo = sub.add_parser(
        "demo", help="a shipped model localizing a robot in a house generated on the spot"
    )
    option(demo, "--out", "output directory", flags.DEMO("out"),
            type=flags.output(directory=True))  # fmt: skip
    option(demo, "--seed", "the house's and the filter's seed", flags.DEMO("seed"),
            type=flags.integer(0))  # fmt: skip
    model_flag(demo, "a model file or a shipped name", flags.SHIPPED_MODELS,
                shown=flags.DEMO("model"))  # fmt: skip
    option(demo, "--particles", "K", flags.DEMO("particles"), type=flags.integer(1))
    demo.set_defaults(func=_cmd_demo)

    from pfnets.bench import BENCHMARKS

    bench = sub.add_parser("bench", help="benchmarks of this machine (timings, not tests)")
    bench.add_argument("--json", action="store_true", help="one line of JSON")
    bench.add_argument("--quick", action="store_true", help="fewer repetitions")
    bench.add_argument("--profile", action="store_true",
                       help="also time each stage of the generation benchmark (in the JSON as "
                       "generation.stages; a table on stderr without --json)")  # fmt: skip
    option(bench, "--only", "run only these benchmarks (repeatable)", "all", action="append",
            choices=BENCHMARKS)  # fmt: skip
    bench.set_defaults(func=_cmd_bench)

    models = sub.add_parser("models", help="the shipped models: kind, sensor, generation, "
                            "figures from their model cards")  # fmt: skip
    common(models, json="JSON instead of a table", quiet=False)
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
        option(exp, flag, what, "%(default)s", default=default, **typed)
    option(exp, "--split", "the split", "%(default)s", names=flags.SPLITS, default="test")
    option(exp, "--max-trajectories", "per cell, evenly spread", "all", type=flags.integer(1))
    option(exp, "--workers", "processes that evaluate a cell (`pfnets evaluate --workers`)", "1",
           type=flags.integer(1))  # fmt: skip
    for flag, what in (("--row", "rows (e.g. hf-staged)"), ("--column", "columns (e.g. lidar_w)")):
        option(exp, flag, f"only these {what}, repeatable", "all", action="append")
    exp.add_argument("--no-train", dest="train", action="store_false", help="only existing models")
    common(exp, json="a JSON summary of what was run", quiet=True)
    exp.set_defaults(func=_cmd_experiments)


def _add_export(sub: Any) -> None:
    """The ``export`` subcommand."""
    ex = sub.add_parser("export", help="export a model's observation model to TorchScript or ONNX")
    model_flag(ex, "a PF-net model file (camera or depth sensor) or shipped name",
                flags.EXPORTABLE_MODELS, required=True)  # fmt: skip
    option(ex, "--out", "the file to write (FILE.pt or FILE.onnx)",
            type=flags.output(directory=False), required=True)  # fmt: skip
    option(ex, "--format", "a contradicting --out suffix is refused",
            "from the --out suffix: .pt, .onnx", choices=["torchscript", "onnx"])  # fmt: skip
    ex.add_argument("--check", action="store_true", help="compare the file with the eager model")
    common(ex, quiet=False)
    ex.set_defaults(func=_cmd_export)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``pfnets`` command."""
    parser = Parser(
        prog="pfnets",
        description="Particle Filter Networks: simulated houses, training, evaluation, real logs.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {pfnets.__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    for add in (_add_data, _add_train_and_evaluate, _add_demo_bench_models, _add_experiments,
                add_map, add_localize, add_finetune, _add_export):  # fmt: skip
        add(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``pfnets`` console script."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except ValueError as e:  # pfnets' errors (PfnetsError) and bad values from libraries
        message = with_flag(str(e), args.command_flags)
    except OSError as e:  # a file that could not be read or written, named by the error
        message = (f"{e.filename}: " if e.filename else "") + str(e.strerror or e)
    except KeyboardInterrupt:
        print("pfnets: interrupted", file=sys.stderr)
        return 130
    print(f"{args.command_prog}: error: {message}", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
