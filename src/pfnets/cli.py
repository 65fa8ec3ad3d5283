"""The ``pfnets`` command: a thin layer over functions a user can import.

Every subcommand parses its flags, calls one library function and prints its
result (``--json`` for machines). Bad input ends with a one-line error naming
the flag, file or key, and exit status 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from typing import Any

__all__ = ["main", "build_parser"]


class _Parser(argparse.ArgumentParser):
    """Argument errors as one line naming the flag (no usage dump), exit status 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message}\n")


def _nonnegative_int(flag: str):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{flag}: expected an integer, got {text!r}") from None
        if value < 0:
            raise argparse.ArgumentTypeError(f"{flag}: expected a count >= 0, got {value}")
        return value

    return parse


def _nonnegative_float(flag: str):
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{flag}: expected a number, got {text!r}") from None
        if not value >= 0:
            raise argparse.ArgumentTypeError(f"{flag}: expected a value >= 0, got {value}")
        return value

    return parse


def _positive_int(flag: str):
    def parse(text: str) -> int:
        value = _nonnegative_int(flag)(text)
        if value < 1:
            raise argparse.ArgumentTypeError(f"{flag}: expected a count >= 1, got {value}")
        return value

    return parse


def _cmd_data_generate(args: argparse.Namespace) -> int:
    from pfnets.config import apply_overrides
    from pfnets.data.config import preset
    from pfnets.data.generate import generate_dataset, parse_shard

    config = apply_overrides(preset(args.preset), args.overrides)
    summary = generate_dataset(
        args.out,
        config,
        seed=args.seed,
        workers=args.workers,
        shard=parse_shard(args.shard),
        progress=not args.quiet,
    )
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
        raise ValueError(f"--index: expected 0..{len(probe) - 1} for split {args.split}")
    h = probe._index[args.index][0]
    sensors = tuple(probe.attrs(h)["sensors"])
    ds = TrajectoryDataset(args.dir, args.split, sensors=sensors, room_ids=True, generation=None)
    item = ds[args.index]
    path = show_trajectory_item(
        item,
        ds.plan(h),
        args.out,
        title=f"{args.split} trajectory {args.index} ({ds.files[h].name})",
    )
    print(path)
    return 0


def _cmd_train(args: argparse.Namespace) -> int:
    from pfnets.config import apply_overrides, load_yaml
    from pfnets.training import TrainConfig, train

    config = load_yaml(TrainConfig, args.config) if args.config else TrainConfig()
    config = apply_overrides(config, args.overrides)
    if args.data:
        config = apply_overrides(config, [f"data={args.data}"])
    summary = train(
        config,
        args.out,
        resume=args.resume,
        progress=not args.quiet,
        resume_overrides=args.overrides if args.resume else (),
    )
    print(
        json.dumps(summary)
        if args.json
        else f"trained to epoch {summary['epoch']} ({summary['global_step']} steps, "
        f"{summary['elapsed_s']:.0f} s); model: {args.out}/model.pt"
    )
    return 0


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from pfnets.evaluate import evaluate, metrics_markdown, task_config
    from pfnets.localization.classical import CLASSICAL_KINDS, classical_model

    config = task_config(
        args.task,
        particles=args.particles,
        steps=args.steps,
        seed=args.seed,
        batch_size=args.batch_size,
        max_trajectories=args.max_trajectories,
        split=args.split,
        device=args.device,
        resample=args.resample,
        sigma_t=args.sigma_t,
        sigma_r_deg=args.sigma_r_deg,
        # Noise asked for by flag is applied even to a model that learned its own.
        force_noise=args.sigma_t is not None or args.sigma_r_deg is not None or None,
    )
    model = args.model
    if model in CLASSICAL_KINDS:
        fields = {"sensor": args.sensor} if args.sensor else {}
        model = classical_model(model, args.overrides, **fields)
    elif args.sensor or args.overrides:
        raise ValueError(
            f"--sensor and key=value settings are for the classical models "
            f"{list(CLASSICAL_KINDS)}; a trained model reads the sensor it was trained on"
        )
    out = args.out or f"runs/eval-{args.task}"
    metrics = evaluate(model, args.data, config, out=out, progress=not args.quiet)
    print(json.dumps(metrics) if args.json else metrics_markdown(metrics) + f"\nreport: {out}")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from pfnets.demo import run_demo

    m = run_demo(args.out, seed=args.seed, model=args.model, particles=args.particles)
    errors = m["error_per_step_cm"]
    print("step  error (cm)  Odometry-NF (cm)")
    for t, (e, o) in enumerate(zip(errors, m["odometry_nf"]["error_per_step_cm"], strict=True)):
        print(f"{t:4d}  {e:10.1f}  {o:16.1f}")
    verdict = "succeeded" if m["success_rate"] == 1.0 else "did not succeed"
    print(
        f"PF-net {verdict} (the paper's criterion: error below 1 m at each of the last "
        f"{m['success_window']} steps); final error {errors[-1]:.0f} cm"
    )
    for name, path in m["figures"].items():
        print(f"{name}: {path}")
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from pfnets.bench import run_bench

    result = run_bench(quick=args.quick, only=args.only)
    print(json.dumps(result, indent=None if args.json else 1))
    return 0


def _cmd_map_build(args: argparse.Namespace) -> int:
    from pfnets.io import read_carmen, write_ros_map
    from pfnets.mapping import MappingConfig, build_map, scan_indices

    log = read_carmen(args.log, skip_bad_lines=args.skip_bad_lines)
    config = MappingConfig(resolution=args.resolution, scans=args.scans)
    grid = build_map(log, config)
    image = write_ros_map(grid, args.out, image_format=args.image_format)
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


def _cmd_localize(args: argparse.Namespace) -> int:
    from pfnets.io import read_carmen, read_ros_map
    from pfnets.localize import LocalizeConfig, localize_log, write_outputs

    grid = read_ros_map(args.map)
    log = read_carmen(args.log, skip_bad_lines=args.skip_bad_lines)
    config = LocalizeConfig(
        model=args.model, init=args.init, particles=args.particles, beams=args.beams,
        sigma_hit=args.sigma_hit, seed=args.seed, overrides=tuple(args.overrides),
    )  # fmt: skip
    result = localize_log(log, grid, config, progress=not args.quiet)
    paths = write_outputs(result, grid, args.out)
    m = result.metrics
    if args.json:
        keys = ("mean_error_m", "p95_error_m", "converged_at_scan", "ms_per_scan",
                "scans", "particles", "skipped_lines")  # fmt: skip
        print(json.dumps({k: m.get(k) for k in keys} | {"report": str(paths["json"])}))
        return 0
    print(f"{m['scans']} scans, {m['model']}, {m['init']} (K = {m['particles']}): "
          f"{m['ms_per_scan']:.2f} ms per scan")  # fmt: skip
    if "mean_error_m" in m:
        print(
            f"error over the {config.score}-numbered scans: mean {m['mean_error_m']:.3f} m, "
            f"95th percentile {m['p95_error_m']:.3f} m; converged at scan "
            f"{m['converged_at_scan']} (error < {config.converge_radius} m to the end)"
        )
    else:
        print(m["note"])
    if log.skipped_lines:
        print(f"{log.skipped_lines} bad lines skipped")
    for kind, path in paths.items():
        print(f"{kind}: {path}")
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


#: Library errors name the value ("particles: ..."); the command names the flag that
#: set it. Value name -> flag, for the values that come from flags.
_FLAGS: dict[str, str] = {
    "task": "--task",
    "particles": "--particles",
    "steps": "--steps",
    "batch_size": "--batch-size",
    "model": "--model",
    "resume": "--resume",
    "device": "--device",
    "sigma_t, sigma_r_deg": "--sigma-t, --sigma-r-deg",
    "split": "--split",
    "init": "--init",
    "beams, max_range, sigma_hit": "--beams, --sigma-hit",
}


def _with_flag(message: str) -> str:
    """The first line of ``message``, its leading value name replaced by that value's flag."""
    first = message.splitlines()[0] if message else message
    name, sep, rest = first.partition(": ")
    flag = _FLAGS.get(name)
    return f"{flag}: {rest}" if sep and flag is not None else first


def _add_data(sub: Any) -> None:
    """The ``data`` subcommands: generate, stats, show."""
    data = sub.add_parser("data", help="generate, summarize and draw trajectory datasets")
    dsub = data.add_subparsers(dest="data_command", required=True)

    gen = dsub.add_parser("generate", help="generate a dataset (train / valid / test splits)")
    gen.add_argument("--preset", required=True, choices=("tiny", "small", "paper"))
    gen.add_argument("--out", required=True, help="dataset directory")
    gen.add_argument("--seed", type=_nonnegative_int("--seed"), default=0)
    gen.add_argument("--workers", type=_positive_int("--workers"), default=1)
    gen.add_argument("--shard", default="0/1", help="I/N: make only units I, I+N, I+2N, ...")
    gen.add_argument("--json", action="store_true", help="end with a JSON summary")
    gen.add_argument("--quiet", action="store_true", help="no progress bar")
    gen.add_argument(
        "overrides",
        nargs="*",
        metavar="key=value",
        help="config overrides, e.g. train.houses=10 sensor.render_size=112",
    )
    gen.set_defaults(func=_cmd_data_generate)

    stats = dsub.add_parser("stats", help="houses, rooms, trajectories, steps, areas per split")
    stats.add_argument("dir")
    stats.add_argument("--json", action="store_true")
    stats.set_defaults(func=_cmd_data_stats)

    show = dsub.add_parser("show", help="draw a house, a trajectory and its sensor frames")
    show.add_argument("dir")
    show.add_argument("--out", required=True, help="PNG file to write")
    show.add_argument("--split", default="train", choices=("train", "valid", "test"))
    show.add_argument("--index", type=_nonnegative_int("--index"), default=0)
    show.set_defaults(func=_cmd_data_show)


def _add_train_and_evaluate(sub: Any) -> None:
    """The ``train`` and ``evaluate`` subcommands."""
    tr = sub.add_parser("train", help="train PF-net end to end (the paper's recipe by default)")
    tr.add_argument("--config", help="YAML file of TrainConfig values (see configs/)")
    tr.add_argument("--data", help="dataset directory (overrides the config's data)")
    tr.add_argument("--out", default="runs/train", help="run directory (checkpoints, logs)")
    tr.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt")
    tr.add_argument("--json", action="store_true")
    tr.add_argument("--quiet", action="store_true", help="no progress bar")
    tr.add_argument(
        "overrides",
        nargs="*",
        metavar="key=value",
        help="config overrides, e.g. epochs=2 model.sensor=depth batch_size=8",
    )
    tr.set_defaults(func=_cmd_train)

    ev = sub.add_parser("evaluate", help="evaluate a model and Odometry-NF (paper's protocol)")
    ev.add_argument(
        "--model",
        required=True,
        help="a model file, a shipped name (rgb, depth), or a classical filter: beam, "
        "likelihood-field",
    )
    ev.add_argument(
        "--sensor",
        choices=("lidar_w", "lidar"),
        help="the scan a classical filter reads (default lidar_w)",
    )
    ev.add_argument(
        "overrides",
        nargs="*",
        metavar="key=value",
        help="classical filter settings, e.g. sigma_hit=0.1 combine=amcl motion=amcl",
    )
    ev.add_argument("--data", required=True, help="dataset directory")
    ev.add_argument(
        "--task", required=True, choices=("tracking", "one-room", "two-rooms", "all-rooms")
    )
    ev.add_argument("--particles", type=_positive_int("--particles"))
    ev.add_argument("--steps", type=_positive_int("--steps"), help="steps per trajectory")
    ev.add_argument(
        "--max-trajectories",
        type=_positive_int("--max-trajectories"),
        help="evaluate N trajectories evenly spread over the split (default: all)",
    )
    ev.add_argument("--batch-size", type=_positive_int("--batch-size"))
    ev.add_argument(
        "--resample",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="systematic resampling every step (default: per task)",
    )
    ev.add_argument(
        "--sigma-t",
        type=_nonnegative_float("--sigma-t"),
        help="transition noise on x, y, metres (default: per task)",
    )
    ev.add_argument(
        "--sigma-r-deg",
        type=_nonnegative_float("--sigma-r-deg"),
        help="transition noise on the heading, degrees (default: per task)",
    )
    ev.add_argument("--split", default="test", choices=("train", "valid", "test"))
    ev.add_argument("--seed", type=_nonnegative_int("--seed"), default=0)
    ev.add_argument("--device", default="auto", choices=("auto", "cpu", "cuda"))
    ev.add_argument("--out", help="report directory (default runs/eval-TASK)")
    ev.add_argument("--json", action="store_true")
    ev.add_argument("--quiet", action="store_true")
    ev.set_defaults(func=_cmd_evaluate)


def _add_demo_and_bench(sub: Any) -> None:
    """The ``demo`` and ``bench`` subcommands."""
    demo = sub.add_parser("demo", help="PF-net localizing a robot in a house generated on the spot")
    demo.add_argument("--out", default="demo", help="output directory")
    demo.add_argument("--seed", type=_nonnegative_int("--seed"), default=0)
    demo.add_argument("--model", default="rgb", help="a model file or a shipped name")
    demo.add_argument("--particles", type=_positive_int("--particles"), default=1000)
    demo.set_defaults(func=_cmd_demo)

    bench = sub.add_parser("bench", help="benchmarks of this machine (timings, not tests)")
    bench.add_argument("--json", action="store_true", help="one line of JSON")
    bench.add_argument("--quick", action="store_true", help="fewer repetitions")
    from pfnets.bench import BENCHMARKS

    bench.add_argument(
        "--only",
        action="append",
        choices=BENCHMARKS,
        help="run only these benchmarks (repeatable)",
    )
    bench.set_defaults(func=_cmd_bench)


def _add_real(sub: Any) -> None:
    """The real-robot subcommands: ``map build``, ``localize``, ``export``."""
    mp = sub.add_parser("map", help="occupancy maps (ROS map_server format) from robot logs")
    msub = mp.add_subparsers(dest="map_command", required=True)
    build = msub.add_parser("build", help="map a CARMEN log's scans at their (corrected) poses")
    build.add_argument("--log", required=True, help="a CARMEN log (plain or .gz)")
    build.add_argument("--out", required=True, help="the map's YAML file (the image goes beside)")
    build.add_argument("--resolution", type=_nonnegative_float("--resolution"), default=0.05,
                       help="metres per pixel (default 0.05)")  # fmt: skip
    build.add_argument("--scans", choices=("even", "odd", "all"), default="even",
                       help="the scans mapped (default even: the odd ones stay unseen for "
                            "scoring `pfnets localize`)")  # fmt: skip
    build.add_argument("--image-format", choices=("pgm", "png"), default="pgm")
    build.add_argument("--skip-bad-lines", action="store_true",
                       help="skip (and count) malformed log lines instead of failing")  # fmt: skip
    build.add_argument("--json", action="store_true", help="one line of JSON")
    build.set_defaults(func=_cmd_map_build)

    loc = sub.add_parser("localize", help="run a filter over a CARMEN log on a ROS map")
    loc.add_argument("--map", required=True, help="a ROS map_server YAML")
    loc.add_argument("--log", required=True, help="a CARMEN log (plain or .gz)")
    loc.add_argument("--model", default="likelihood-field",
                     help="beam, likelihood-field (default) or a model file")  # fmt: skip
    loc.add_argument(
        "--init",
        choices=("tracking", "global"),
        default="tracking",
        help="tracking: around the first scan's pose; global: uniform",
    )
    loc.add_argument("--particles", type=_positive_int("--particles"), default=None,
                     help="K (default 2,000 tracking; 100,000 global, "
                          "thinned to 2,000 once the belief has gathered)")  # fmt: skip
    loc.add_argument("--beams", type=_positive_int("--beams"), default=60,
                     help="use about this many beams of each scan (default 60)")  # fmt: skip
    loc.add_argument("--sigma-hit", type=_nonnegative_float("--sigma-hit"), default=None,
                     help="metres (default 0.1 tracking, 0.3 global)")  # fmt: skip
    loc.add_argument("--seed", type=_nonnegative_int("--seed"), default=0)
    loc.add_argument("--out", default="runs/localize", help="output directory")
    loc.add_argument("--skip-bad-lines", action="store_true",
                     help="skip (and count) malformed log lines instead of failing")  # fmt: skip
    loc.add_argument("--json", action="store_true", help="one line of JSON")
    loc.add_argument("--quiet", action="store_true", help="no progress bar")
    loc.add_argument("overrides", nargs="*", metavar="key=value",
                     help="classical model settings, e.g. z_rand=0.1")  # fmt: skip
    loc.set_defaults(func=_cmd_localize)

    ex = sub.add_parser("export", help="export a model's observation model to TorchScript or ONNX")
    ex.add_argument("--model", required=True, help="a model file or a shipped name")
    ex.add_argument("--out", required=True, help="the file to write (FILE.pt or FILE.onnx)")
    ex.add_argument("--format", choices=["torchscript", "onnx"], default=None,
                    help="default: from the --out suffix (.pt, .onnx); a contradicting "
                    "suffix is refused")  # fmt: skip
    ex.add_argument("--check", action="store_true", help="compare the file with the eager model")
    ex.add_argument("--json", action="store_true", help="one line of JSON")
    ex.set_defaults(func=_cmd_export)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``pfnets`` command."""
    parser = _Parser(
        prog="pfnets",
        description="Particle Filter Networks: simulated houses, training, evaluation, real logs.",
    )
    sub = parser.add_subparsers(dest="command", required=True)

    _add_data(sub)
    _add_train_and_evaluate(sub)
    _add_demo_and_bench(sub)
    _add_real(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``pfnets`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except ValueError as e:  # pfnets' errors (PfnetsError) and bad values from libraries
        print(f"pfnets: error: {_with_flag(str(e))}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("pfnets: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
