"""The ``pfnets`` commands over real robot logs: ``map build``, ``localize`` and
``finetune`` (a ROS map_server map and a CARMEN log or a ROS bag), each a thin layer over
:mod:`pfnets.robot` as the rest of :mod:`pfnets.cli`."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from pfnets import cli_flags as flags
from pfnets.cli_base import common, given, model_flag, option
from pfnets.errors import ConfigError

__all__ = ["add_map", "add_localize", "add_finetune"]


def _cmd_map_build(args: argparse.Namespace) -> int:
    from pfnets.io import write_ros_map
    from pfnets.robot.log_mapping import MappingConfig, build_map, scan_indices

    config = MappingConfig(**given(args, *flags.fields_of(MappingConfig)))
    log = _read_log(args)
    grid = build_map(log, config)
    image = write_ros_map(grid, args.out, **given(args, "image_format"))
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
            f"the {summary['scans_used']} {config.scans} scans of {args.log or args.bag}{skipped}"
        )
    return 0


def _cmd_finetune(args: argparse.Namespace) -> int:
    from pfnets.io import read_ros_map
    from pfnets.localization import save_model
    from pfnets.robot.log_finetune import FinetuneConfig, finetune_log, write_card
    from pfnets.robot.log_localization import LocalizeConfig
    from pfnets.robot.report import finetune_lines

    config = FinetuneConfig(**given(args, *flags.fields_of(FinetuneConfig)))
    localize = LocalizeConfig(**given(args, "sectors", "seed"))
    teacher = None
    if args.teacher is not None:
        from pfnets.robot.log_teacher import TeacherConfig

        teacher = TeacherConfig(args.teacher, **given(args, "max_spread"))
    elif args.max_spread is not None:
        raise ConfigError("argument --teacher-spread: it sets the --teacher's spread")
    grid = read_ros_map(args.map)
    log = _read_log(args)
    model, record = finetune_log(args.model, log, grid, config, localize,
                                 **given(args, "scales"), progress=not args.quiet,
                                 teacher=teacher)  # fmt: skip
    Path(args.out).mkdir(parents=True, exist_ok=True)
    path = save_model(Path(args.out) / "model.pt", model, {"finetune": record})
    card = write_card(Path(args.out) / "README.md", record)
    if args.json:
        print(json.dumps({"model": str(path), "card": str(card)} | record))
        return 0
    print("\n".join(finetune_lines(record, len(log.scans), path, card)))
    print(f"score it on the rest: pfnets localize --model {path} --map {args.map} {_source(args)}")
    return 0


def _cmd_localize(args: argparse.Namespace) -> int:
    from pfnets.io import read_ros_map, write_pose_bag
    from pfnets.localization import ClassicalConfig
    from pfnets.robot.log_localization import LocalizeConfig, localize_log, write_outputs
    from pfnets.robot.report import localize_lines, localize_summary

    # --recovery: AMCL's random-particle injection at ClassicalConfig's rates.
    rates = tuple(flags.default_of(ClassicalConfig, k) for k in ("alpha_slow", "alpha_fast"))
    recovery: dict[str, Any] = {"recovery": rates} if args.amcl_recovery else {}
    config = LocalizeConfig(**given(args, *flags.fields_of(LocalizeConfig)), **recovery)
    grid = read_ros_map(args.map)
    log = _read_log(args)
    if args.cloud is not None and not args.pose_bag:
        raise ConfigError("argument --cloud: the particle cloud is written with --pose-bag")
    cloud = (200 if args.cloud is None else args.cloud) if args.pose_bag else 0
    result = localize_log(log, grid, config, progress=not args.quiet, cloud=cloud)
    scored_from = result.metrics["config"]["score_from"]
    if config.score_from is None and scored_from:  # on stderr with --json: one JSON line
        print(f"{config.model} was fine-tuned on this log's first {scored_from} scans: "
              f"scoring from scan {scored_from} on",
              file=sys.stderr if args.json else sys.stdout)  # fmt: skip
    paths = write_outputs(result, grid, args.out)
    if args.pose_bag:  # ROS AMCL's /amcl_pose, the robot's (base frame's) poses
        paths["bag"] = write_pose_bag(args.pose_bag, result.timestamps, result.estimates,
                                      result.covariances, result.particles,
                                      ros2=not args.pose_bag.endswith(".bag"),
                                      laser_pose=getattr(log, "laser_pose", None))  # fmt: skip
    if args.json:
        for w in result.metrics["warnings"]:  # the JSON line on stdout, the warnings beside
            print(f"pfnets localize: warning: {w}", file=sys.stderr)
        print(json.dumps(localize_summary(result.metrics, paths)))
    else:
        print("\n".join(localize_lines(result.metrics, config, paths)))
    return 0


def _read_log(args: argparse.Namespace) -> Any:
    """The log of ``--log`` (CARMEN) or ``--bag`` (a ROS bag, with its topic flags)."""
    from pfnets.io import read_robot_log

    bag = ("log", "bag", "scan_topic", "odom_topic", "truth_topic", "laser_pose")
    return read_robot_log(**given(args, *bag), skip_bad_lines=args.skip_bad_lines)


def _source(args: argparse.Namespace) -> str:
    """The flags that name the log again (``--log``, or ``--bag`` and its topics)."""
    if args.log:
        return f"--log {args.log}"
    topics = [f"--{k.replace('_', '-')} {getattr(args, k)}"
              for k in ("scan_topic", "odom_topic", "truth_topic") if getattr(args, k)]  # fmt: skip
    return " ".join([f"--bag {args.bag}", *topics])


# ------------------------------------------------------------------------- the parsers


def _log_source(parser: argparse.ArgumentParser) -> None:
    """``--log`` or ``--bag`` (one of them, required) and the bag's flags."""
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--log", help="a CARMEN log, plain or .gz (default none: this or --bag)")
    source.add_argument("--bag", help="a ROS bag: a ROS 1 .bag file or a ROS 2 bag folder "
                        "(default none: this or --log)")  # fmt: skip
    parser.flags.update(log="--log", bag="--bag")  # type: ignore[attr-defined]
    for kind, what, shown in (("scan", "LaserScan", "its only one"),
                              ("odom", "Odometry", "its only one, else /tf"),
                              ("truth", "ground-truth pose", "none")):  # fmt: skip
        option(parser, f"--{kind}-topic", f"the bag's {what} topic", shown)
    option(parser, "--laser-pose", "the laser's mounting pose on the robot, m m rad",
           "the bag's /tf_static", nargs=3, type=float, metavar=("X", "Y", "YAW"))  # fmt: skip


def _add_log_run(sub: Any, name: str, help: str, out: str) -> argparse.ArgumentParser:
    """A command over a ROS map and a robot log (CARMEN or ROS bag) that writes into
    ``out`` (its default)."""
    parser: argparse.ArgumentParser = sub.add_parser(name, help=help)
    option(parser, "--map", "a ROS map_server YAML", required=True)
    _log_source(parser)
    option(parser, "--out", "output directory", "%(default)s",
            type=flags.output(directory=True), default=out)  # fmt: skip
    parser.add_argument("--skip-bad-lines", action="store_true",
                        help="skip (and count) malformed log lines instead of failing")  # fmt: skip
    return parser


def add_map(sub: Any) -> None:
    """The ``map build`` subcommand."""
    mp = sub.add_parser("map", help="occupancy maps (ROS map_server format) from robot logs")
    msub = mp.add_subparsers(dest="map_command", required=True)
    build = msub.add_parser("build", help="map a log's scans at their (corrected) poses")
    _log_source(build)
    option(build, "--out", "the map's YAML file (the image goes beside)",
            type=flags.output(directory=False), required=True)  # fmt: skip
    option(build, "--resolution", "metres per pixel", flags.resolutions(),
            type=flags.number("> 0"))  # fmt: skip
    option(build, "--scans", "the scans mapped (even: the odd ones stay unseen for scoring "
            "`pfnets localize`)", flags.MAPPING("scans"),
            choices=("even", "odd", "all"))  # fmt: skip
    option(build, "--image-format", "the image beside the YAML",
            flags.WRITE_MAP("image_format"), choices=("pgm", "png"))  # fmt: skip
    build.add_argument("--skip-bad-lines", action="store_true",
                       help="skip (and count) malformed log lines instead of failing")  # fmt: skip
    common(build, quiet=False)
    build.set_defaults(func=_cmd_map_build)


def add_localize(sub: Any) -> None:
    """The ``localize`` subcommand."""
    loc = _add_log_run(sub, "localize", "run a filter over a CARMEN log or ROS bag on a ROS map",
                       "runs/localize")  # fmt: skip
    model_flag(loc, "a laser filter (%(built)s), a LIDAR model file or shipped name",
                flags.LASER_MODELS, flags.SCAN_FILTERS, shown=flags.LOCALIZE("model"))  # fmt: skip
    option(loc, "--init", "tracking: around the first scan's pose; global: uniform",
            flags.LOCALIZE("init"), choices=("tracking", "global"))  # fmt: skip
    option(loc, "--particles", "K", flags.localize_particles(), type=flags.integer(1))
    option(loc, "--beams", "use about this many beams of each scan", flags.LOCALIZE("beams"),
            type=flags.integer(1))  # fmt: skip
    option(loc, "--sigma-hit", "metres", flags.by_init("hit_sigma"), type=flags.number("> 0"))
    option(loc, "--keep-on-map", "metres: particles farther from the map's free space get "
            "zero weight (off: no such rule)", flags.LOCALIZE("keep_on_map"),
            type=flags.off_or(flags.number(">= 0")))  # fmt: skip
    option(loc, "--motion-outliers", "share of particles per scan that allow for gross "
            "odometry errors (0: none)", flags.LOCALIZE("motion_outliers"),
            type=flags.share)  # fmt: skip
    option(loc, "--relocalize", "DROP,SCANS: the likelihood field localizes globally afresh "
            "after SCANS scans in a row DROP below its running log evidence (a kidnap; off)",
            flags.LOCALIZE("relocalize"), type=flags.off_or(flags.drop_scans))  # fmt: skip
    option(loc, "--relocalize-learned", "SPREADS,SCANS: the same for a learned model, DROP in "
           "running standard deviations of its evidence; it localizes afresh with the "
           "likelihood field, then takes over again (off)", flags.LOCALIZE("relocalize_learned"),
           type=flags.off_or(flags.drop_scans))  # fmt: skip
    option(loc, "--relocalize-field", "DROP,SCANS: a learned model also localizes afresh "
           "when the likelihood field's evidence of its belief stays DROP nats below its "
           "running average for SCANS scans (off)", flags.LOCALIZE("relocalize_field"),
           type=flags.off_or(flags.drop_scans))  # fmt: skip
    recovery = loc.add_argument("--recovery", dest="amcl_recovery", action="store_true",
                                help="AMCL's random-particle injection at ClassicalConfig's "
                                "alpha_slow, alpha_fast (%(rates)s)")  # fmt: skip
    recovery.rates = flags.recovery_rates()  # type: ignore[attr-defined]
    option(loc, "--sectors", "a learned LIDAR model's views of the scan: auto (the fewest of "
            "its field of view that tile the scan's), ahead, or heading offsets in degrees, "
            "e.g. 60,0,-60", "auto", type=flags.views)  # fmt: skip
    option(
        loc, "--score-from", "score from this scan on", flags.score_start(), type=flags.integer(0)
    )
    option(loc, "--seed", "seeds every draw", flags.LOCALIZE("seed"), type=flags.integer(0))
    option(loc, "--odometry", "the motion between scans: the log's, or laser odometry by "
           "matching each scan to the one before (scans)", flags.LOCALIZE("odometry"),
           choices=("log", "scans"))  # fmt: skip
    option(loc, "--scan-match", "share of the particles drawn, after each motion, around "
           "where the scan fits the map best near the belief (0: off)",
           flags.LOCALIZE("scan_match"), type=flags.share)  # fmt: skip
    option(loc, "--global-start", "a global belief uniform on the free space, or around the "
           "poses where the first scan fits the map best (search)",
           flags.LOCALIZE("global_start"), choices=("uniform", "search"))  # fmt: skip
    option(loc, "--pose-bag", "also write the estimates as ROS AMCL's /amcl_pose: a .bag file, "
           "or a ROS 2 bag folder", "none", type=flags.output(directory=False))  # fmt: skip
    option(loc, "--cloud", "particles per scan the --pose-bag shows on /particlecloud, drawn "
           "by weight (0: no cloud)", "200", type=flags.integer(0))  # fmt: skip
    common(loc, "classical model settings, e.g. z_rand=0.1")
    loc.set_defaults(func=_cmd_localize)


def add_finetune(sub: Any) -> None:
    """The ``finetune`` subcommand."""
    ft = _add_log_run(sub, "finetune", "fine-tune a LIDAR PF-net on the first part of a "
                      "log, at its corrected poses or a --teacher's", "runs/finetune")  # fmt: skip
    model_flag(ft, "a LIDAR PF-net file or shipped name", flags.LASER_MODELS,
                shown="%(default)s", default="staged-lidar-w")  # fmt: skip
    option(ft, "--train-share", "the first share of the scans trained on; `pfnets localize` "
            "scores the rest", flags.FINETUNE("train_share"), type=flags.number())  # fmt: skip
    option(ft, "--steps", "optimizer steps", flags.FINETUNE("steps"), type=flags.integer(1))
    option(ft, "--sectors", "the views trained and read, as `pfnets localize --sectors`",
            "auto", type=flags.views)  # fmt: skip
    option(ft, "--scales", "observation_scale candidates, chosen on the trained scans",
            flags.FINETUNE_LOG("scales"), type=flags.numbers)  # fmt: skip
    option(ft, "--teacher", "self-training: the labels are this classical filter's poses "
           "(global start), no corrected pose read", "none: the log's corrected poses",
           names=flags.SCAN_FILTERS)  # fmt: skip
    option(ft, "--teacher-spread", "metres: scans where the teacher's position spread is "
           "above are not trained on", flags.TEACHER("max_spread"), dest="max_spread",
           type=flags.number("> 0"))  # fmt: skip
    option(ft, "--seed", "seeds the batches and the candidates", flags.FINETUNE("seed"),
            type=flags.integer(0))  # fmt: skip
    common(ft)
    ft.set_defaults(func=_cmd_finetune)
