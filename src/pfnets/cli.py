"""The ``pfnets`` command: a thin layer over functions a user can import.

Every subcommand parses its flags, calls one library function and prints its
result (``--json`` for machines). Bad input ends with a one-line error naming
the flag, file or key, and exit status 2.
"""

from __future__ import annotations

import argparse
import functools
import importlib
import json
import os
import sys
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TypeVar

from pfnets.errors import ConfigError

__all__ = ["main", "build_parser"]

T = TypeVar("T")


class _Parser(argparse.ArgumentParser):
    """Argument errors as one line naming the flag (no usage dump), exit status 2."""

    # argparse types error() as NoReturn; exit() never returns either, the stub says None.
    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message}\n")


class _Owned(Sequence[str]):
    """Names another module defines (``module.attribute``), imported when first read.

    Each list of names (tasks, splits, devices, presets, shipped models) is written
    once, in the module that owns the concept; reading it lazily keeps building the
    parser (and ``pfnets --help``) free of torch and numba. argparse reads it as
    ``choices``; ``str()`` lists it in help text.
    """

    def __init__(self, module: str, attribute: str) -> None:
        self.where = (module, attribute)

    @functools.cached_property
    def names(self) -> tuple[str, ...]:
        module, attribute = self.where
        value = getattr(importlib.import_module(module), attribute)
        return tuple(value() if callable(value) else value)

    # Sequence also declares a slice overload; argparse only ever indexes with an int.
    def __getitem__(self, index: int) -> str:  # type: ignore[override]
        return self.names[index]

    def __len__(self) -> int:
        return len(self.names)

    def __str__(self) -> str:
        return ", ".join(self.names)


TASKS = _Owned("pfnets.data.beliefs", "TASKS")
SPLITS = _Owned("pfnets.data.config", "SPLITS")
PRESETS = _Owned("pfnets.data.config", "PRESETS")
DEVICES = _Owned("pfnets.runtime", "DEVICES")
SHIPPED_MODELS = _Owned("pfnets.shipped", "shipped_names")
BUILT_KINDS = _Owned("pfnets.localization.model", "built_kinds")


def _add_model_flag(parser: argparse.ArgumentParser, what: str, **kwargs: Any) -> None:
    """``--model``: ``what`` it takes, then the shipped model names. The names are read
    when help is shown: argparse fills ``%(name)s`` in help from the action's attributes,
    so ``what`` may name the classical filters as ``%(classical)s``."""
    action = parser.add_argument("--model", help=f"{what}; shipped: %(shipped)s", **kwargs)
    # argparse reads any attribute of the action for %(name)s; the stub declares none.
    action.shipped = SHIPPED_MODELS  # type: ignore[attr-defined]
    action.classical = BUILT_KINDS  # type: ignore[attr-defined]


def _add_choice(
    parser: argparse.ArgumentParser, flag: str, names: _Owned, what: str = "", **kwargs: Any
) -> None:
    """A flag whose value is one of ``names``. The metavar keeps argparse from reading
    the names while it builds the parser; they are listed when help is shown."""
    metavar = flag.lstrip("-").upper().replace("-", "_")
    text = f"{what}; one of %(choices)s" if what else "one of %(choices)s"
    parser.add_argument(flag, choices=names, metavar=metavar, help=text, **kwargs)


# The argparse types below name no flag: argparse prefixes their message with
# "argument --flag: ".


def _integer(minimum: int) -> Callable[[str], int]:
    """An argparse type: an integer >= ``minimum``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"expected an integer >= {minimum}, got {value}")
        return value

    return parse


def _off_or(parse: Callable[[str], T]) -> Callable[[str], T | None]:
    """An argparse type: ``off`` (None) or what ``parse`` reads."""

    def parse_or_off(text: str) -> T | None:
        return None if text.strip().lower() == "off" else parse(text)

    return parse_or_off


def _drop_scans(text: str) -> tuple[float, int]:
    """An argparse type: ``DROP,SCANS`` (a number > 0, an integer >= 1)."""
    drop, comma, scans = text.partition(",")
    if not comma:
        raise argparse.ArgumentTypeError(f"expected DROP,SCANS (e.g. 60,5) or off, got {text!r}")
    return _number(positive=True)(drop), _integer(1)(scans)


def _views(text: str) -> tuple[float, ...] | None:
    """An argparse type: ``auto`` (None), ``ahead`` ((0,)) or heading offsets in degrees."""
    word = text.strip().lower()
    if word in ("auto", "ahead"):
        return None if word == "auto" else (0.0,)
    try:
        return tuple(float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected auto, ahead or degrees like 60,0,-60, got {text!r}"
        ) from None


def _numbers(text: str) -> tuple[float, ...]:
    """An argparse type: numbers > 0, comma-separated."""
    return tuple(_number(positive=True)(x) for x in text.split(","))


def _share(text: str) -> float:
    """An argparse type: a share in [0, 1)."""
    value = _number(positive=False)(text)
    if not value < 1:
        raise argparse.ArgumentTypeError(f"expected a share in [0, 1), got {value}")
    return value


def _number(positive: bool) -> Callable[[str], float]:
    """An argparse type: a number > 0 (``positive``) or >= 0."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not (value > 0 if positive else value >= 0):
            bound = "> 0" if positive else ">= 0"
            raise argparse.ArgumentTypeError(f"expected a number {bound}, got {value}")
        return value

    return parse


def _writable_output(text: str, directory: bool) -> str:
    """``text`` when pfnets can write there: a directory (``directory``) or a file.

    Checked before any work starts, by creating (and removing) a probe directory in
    the nearest folder that exists: every pfnets file is written to a temporary name
    beside its target and renamed, so that folder's permission is what counts.
    Raises ConfigError naming the path otherwise.
    """
    path = Path(text)
    if path.exists() and path.is_dir() != directory:
        expected = "a directory" if directory else "a file, not a directory"
        raise ConfigError(f"out: {text} exists and is not {expected}")
    existing = path if directory else path.parent
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir():
        raise ConfigError(f"out: {text} cannot be created: {existing} is not a directory")
    try:
        probe = tempfile.mkdtemp(prefix=".pfnets-probe-", dir=existing)
    except OSError as e:
        raise ConfigError(f"out: {text} cannot be created ({existing}: {e.strerror})") from None
    os.rmdir(probe)
    return text


def _output(directory: bool) -> Callable[[str], str]:
    """An argparse type: a path pfnets can write (see :func:`_writable_output`)."""

    def parse(text: str) -> str:
        try:
            return _writable_output(text, directory)
        except ConfigError as e:
            raise argparse.ArgumentTypeError(str(e).removeprefix("out: ")) from None

    return parse


def _split_overrides(items: Sequence[str], *configs: type) -> tuple[list[str], ...]:
    """``key=value`` items sorted by the config (a dataclass) each key belongs to.

    One list per config, in order; a key of none of them is a ConfigError listing
    every config's keys.
    """
    from dataclasses import fields

    keys = [{f.name for f in fields(c)} for c in configs]
    out: tuple[list[str], ...] = tuple([] for _ in configs)
    for item in items:
        key = item.split("=", 1)[0].strip()
        owner = next((i for i, names in enumerate(keys) if key.split(".")[0] in names), None)
        if owner is None and "=" in item:
            valid = "; ".join(
                f"{c.__name__}: {sorted(names)}" for c, names in zip(configs, keys, strict=True)
            )
            raise ConfigError(f"unknown config key {key!r}; valid keys: {valid}")
        out[owner or 0].append(item)  # an item without '=' is reported by apply_overrides
    return out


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
        raise ConfigError(
            f"--index: expected 0..{len(probe) - 1} for split {args.split}, got {args.index}"
        )
    h = probe.houses_of_items()[args.index]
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
    from pfnets.training.frames import FRAME_KIND, FrameTrainConfig, config_kind, train_frames
    from pfnets.training.pfnet_frames import (
        PFNET_FRAME_KIND,
        PFNetFrameConfig,
        train_pfnet_frames,
    )

    # The config's kind picks the trainer: floorplan-depth (the floor-plan-depth model
    # per frame), pfnet-frames (PF-net's observation model per frame), none (PF-net end
    # to end). All take the same flags and overrides.
    trainers: dict[str | None, tuple[type[Any], Callable[..., dict[str, Any]]]] = {
        None: (TrainConfig, train),
        FRAME_KIND: (FrameTrainConfig, train_frames),
        PFNET_FRAME_KIND: (PFNetFrameConfig, train_pfnet_frames),
    }
    kind = config_kind(args.config, args.out if args.resume else None, args.overrides)
    if kind not in trainers:
        raise ConfigError(
            f"kind: expected one of {[k for k in trainers if k]} (or none: PF-net end to end), "
            f"got {kind!r}"
        )
    config_class, run = trainers[kind]
    config = load_yaml(config_class, args.config) if args.config else config_class()
    config = apply_overrides(config, args.overrides)
    if args.data:
        config = apply_overrides(config, [f"data={args.data}"])
    summary = run(
        config,
        args.out,
        resume=args.resume,
        progress=not args.quiet,
        resume_overrides=tuple(args.overrides) if args.resume else (),
    )
    print(
        json.dumps(summary)
        if args.json
        else f"trained to epoch {summary['epoch']} ({summary['global_step']} steps, "
        f"{summary['elapsed_s']:.0f} s); model: {args.out}/model.pt"
    )
    return 0


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from pfnets.config import apply_overrides
    from pfnets.evaluate import EvalConfig, evaluate, metrics_markdown, task_config
    from pfnets.localization import ClassicalConfig, open_model

    eval_items, classical_items = _split_overrides(args.overrides, EvalConfig, ClassicalConfig)
    keys = [item.split("=", 1)[0].strip() for item in eval_items]
    # The task picks the defaults of every other field, so it is read first; the other
    # key=value items apply after the flags, which are their aliases.
    task, items = args.task, []
    for key, item in zip(keys, eval_items, strict=True):
        if key == "task" and "=" in item:
            task = item.split("=", 1)[1].strip()
        else:
            items.append(item)
    if task is None:
        raise ConfigError(f"task: required (--task or task=), one of {list(TASKS)}")
    config = task_config(
        task,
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
    )
    config = apply_overrides(config, items)
    # Noise asked for explicitly is applied even to a model that learned its own.
    asked = args.sigma_t is not None or args.sigma_r_deg is not None
    if (asked or {"sigma_t", "sigma_r_deg"} & set(keys)) and "force_noise" not in keys:
        config = replace(config, force_noise=True)
    model = args.model
    if model in BUILT_KINDS:
        fields = {"sensor": args.sensor} if args.sensor else {}
        model = open_model(model, items=classical_items, **fields)
    elif args.sensor or classical_items:
        raise ConfigError(
            f"--sensor and key=value settings are for the classical models "
            f"{list(BUILT_KINDS)} (ClassicalConfig keys); a trained model reads the sensor "
            f"it was trained on"
        )
    out = args.out or _writable_output(f"runs/eval-{config.task}", directory=True)
    metrics = evaluate(model, args.data, config, out=out, progress=not args.quiet)
    print(json.dumps(metrics) if args.json else metrics_markdown(metrics) + f"\nreport: {out}")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from pfnets.demo import run_demo
    from pfnets.evaluate import method_name

    m = run_demo(args.out, seed=args.seed, model=args.model, particles=args.particles)
    errors = m["error_per_step_cm"]
    print("step  error (cm)  Odometry-NF (cm)")
    for t, (e, o) in enumerate(zip(errors, m["odometry_nf"]["error_per_step_cm"], strict=True)):
        print(f"{t:4d}  {e:10.1f}  {o:16.1f}")
    verdict = "succeeded" if m["success_rate"] == 1.0 else "did not succeed"
    print(
        f"{method_name(m)} {verdict} (the paper's criterion: error below 1 m at each of the last "
        f"{m['success_window']} steps); final error {errors[-1]:.0f} cm"
    )
    for name, path in m["figures"].items():
        print(f"{name}: {path}")
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from pfnets.bench import run_bench

    result = run_bench(quick=args.quick, only=args.only, profile=args.profile)
    stages = result.get("generation", {}).get("stages")
    if stages and not args.json:
        print(f"{'stage':<14}{'seconds':>9}{'ms/step':>9}{'share':>7}", file=sys.stderr)
        for name, row in stages.items():
            print(
                f"{name:<14}{row['seconds']:>9.2f}{row['ms_per_step']:>9.3f}{row['share']:>7.1%}",
                file=sys.stderr,
            )
    print(json.dumps(result, indent=None if args.json else 1))
    return 0


def _cmd_map_build(args: argparse.Namespace) -> int:
    from pfnets.io import read_carmen, write_ros_map
    from pfnets.robot.log_mapping import MappingConfig, build_map, scan_indices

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


def _finetuned_scans(model: str, log: Any) -> int:
    """The scans of ``log`` that ``model`` (a name or file) was fine-tuned on (0: none)."""
    from pfnets.localization import open_model
    from pfnets.robot.log_finetune import finetuned_scans

    if model in BUILT_KINDS:
        return 0
    return finetuned_scans(open_model(model).file_extra, log)


def _cmd_finetune(args: argparse.Namespace) -> int:
    from pfnets.io import read_carmen, read_ros_map
    from pfnets.localization.model import save_model
    from pfnets.robot.log_finetune import SCALES, FinetuneConfig, finetune_log, write_card
    from pfnets.robot.log_localization import LocalizeConfig

    grid = read_ros_map(args.map)
    log = read_carmen(args.log, skip_bad_lines=args.skip_bad_lines)
    config = FinetuneConfig(train_share=args.train_share, steps=args.steps, seed=args.seed)
    localize = LocalizeConfig(sectors=args.sectors, seed=args.seed)
    scales = args.scales or SCALES
    model, record = finetune_log(
        args.model, log, grid, config, localize, scales, progress=not args.quiet
    )
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = save_model(out / "model.pt", model, {"finetune": record})
    card = write_card(out / "README.md", record)
    if args.json:
        print(json.dumps({"model": str(path), "card": str(card)} | record))
        return 0
    print(f"fine-tuned {args.model} on the first {record['training_scans']} of "
          f"{len(log.scans)} scans of {log.path.name} ({record['seconds']:.0f} s; loss "
          f"{record['loss_first']:.3f} -> {record['loss_last']:.3f}); observation_scale "
          f"{record['observation_scale']:g} chosen on those scans")  # fmt: skip
    print(f"model: {path}\ncard: {card}")
    print(f"score it on the rest: pfnets localize --model {path} --map {args.map} "
          f"--log {args.log}")  # fmt: skip
    return 0


def _cmd_localize(args: argparse.Namespace) -> int:
    from pfnets.io import read_carmen, read_ros_map
    from pfnets.robot.log_localization import LocalizeConfig, localize_log, write_outputs

    grid = read_ros_map(args.map)
    log = read_carmen(args.log, skip_bad_lines=args.skip_bad_lines)
    score_from = args.score_from
    if score_from is None:
        score_from = _finetuned_scans(args.model, log)
        if score_from:
            print(f"{args.model} was fine-tuned on this log's first {score_from} scans: "
                  f"scoring from scan {score_from} on")  # fmt: skip
    config = LocalizeConfig(
        model=args.model, init=args.init, particles=args.particles, beams=args.beams,
        sigma_hit=args.sigma_hit, seed=args.seed, overrides=tuple(args.overrides),
        keep_on_map=args.keep_on_map, motion_outliers=args.motion_outliers,
        recovery=(0.001, 0.1) if args.recovery else None, relocalize=args.relocalize,
        sectors=args.sectors, score_from=score_from,
    )  # fmt: skip
    result = localize_log(log, grid, config, progress=not args.quiet)
    paths = write_outputs(result, grid, args.out)
    m = result.metrics
    if args.json:
        keys = ("mean_error_m", "p95_error_m", "converged_at_scan", "ms_per_scan",
                "first_scan_ms", "scans", "particles", "skipped_lines")  # fmt: skip
        print(json.dumps({k: m.get(k) for k in keys} | {"report": str(paths["json"])}))
        return 0
    print(f"{m['scans']} scans, {m['model']}, {m['init']} (K = {m['particles']}): "
          f"{m['ms_per_scan']:.2f} ms per scan (the first: "
          f"{m['first_scan_ms']:.0f} ms)")  # fmt: skip
    if "mean_error_m" in m:
        print(
            f"error over the {config.score}-numbered scans: mean {m['mean_error_m']:.3f} m, "
            f"95th percentile {m['p95_error_m']:.3f} m; converged at scan "
            f"{m['converged_at_scan']} (error < {config.converge_radius} m to the end)"
        )
    else:
        print(m["note"])
    check = m["odometry_check"]
    drift = (
        f"drift {check['drift_percent']:.1f} m per 100 m (final "
        f"{check['odometry_final_error_m']:.1f} m off after {check['path_length_m']:.0f} m); "
        if check.get("drift_percent") is not None
        else ""
    )
    print(
        f"odometry: {drift}{check['implausible_count']} increments over "
        f"{check['max_speed_m_s']:g} m/s or {check['max_turn_rate_rad_s']:g} rad/s"
        + "".join(
            f"; scan {f['scan']} (line {f['line']}): {f['speed_m_s']:.2f} m/s, "
            f"{f['turn_rate_rad_s']:.2f} rad/s"
            for f in check["implausible"][:3]
        )
        + (
            f"; {check['untimed_increments']} not timed (timestamps do not advance)"
            if check["untimed_increments"]
            else ""
        )  # fmt: skip
    )
    if m["relocalized_at_scans"]:
        print(f"lost and localized afresh at scans {m['relocalized_at_scans']}")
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
    "out": "--out",
    "sensor": "--sensor",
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
    _add_choice(gen, "--preset", PRESETS, required=True)
    gen.add_argument("--out", required=True, type=_output(directory=True),
                     help="dataset directory")  # fmt: skip
    gen.add_argument("--seed", type=_integer(0), default=0)
    gen.add_argument("--workers", type=_integer(1), default=1)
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

    stats = dsub.add_parser(
        "stats",
        help="houses, rooms, trajectories, steps, areas, turns, near-wall frames per split",
    )
    stats.add_argument("dir")
    stats.add_argument("--json", action="store_true")
    stats.set_defaults(func=_cmd_data_stats)

    show = dsub.add_parser("show", help="draw a house, a trajectory and its sensor frames")
    show.add_argument("dir")
    show.add_argument("--out", required=True, type=_output(directory=False),
                      help="PNG file to write")  # fmt: skip
    _add_choice(show, "--split", SPLITS, "default train", default="train")
    show.add_argument("--index", type=_integer(0), default=0)
    show.set_defaults(func=_cmd_data_show)


def _add_train_and_evaluate(sub: Any) -> None:
    """The ``train`` and ``evaluate`` subcommands."""
    tr = sub.add_parser("train", help="train PF-net end to end (the paper's recipe by default)")
    tr.add_argument("--config", help="YAML file of TrainConfig values (see configs/)")
    tr.add_argument("--data", help="dataset directory (overrides the config's data)")
    tr.add_argument("--out", default="runs/train", type=_output(directory=True),
                    help="run directory (checkpoints, logs)")  # fmt: skip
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

    ev = sub.add_parser(
        "evaluate",
        help="evaluate a model and Odometry-NF (paper's protocol)",
        description="The flags from --task to --device are aliases of EvalConfig keys, "
        "--sensor of ClassicalConfig's sensor; key=value sets any EvalConfig key (after the "
        "flags) and, for a classical filter, any ClassicalConfig key.",
    )
    _add_model_flag(
        ev, "a model file, a shipped name, or a classical filter: %(classical)s", required=True
    )
    ev.add_argument(
        "--sensor",
        help="the scan a classical filter reads (ClassicalConfig's sensor, default lidar_w)",
    )
    ev.add_argument(
        "overrides",
        nargs="*",
        metavar="key=value",
        help="EvalConfig keys (e.g. particles=500 max_trajectories=20) and, for a classical "
        "filter, ClassicalConfig keys (e.g. sigma_hit=0.1 combine=amcl motion=amcl)",
    )
    ev.add_argument("--data", required=True, help="dataset directory")
    _add_choice(ev, "--task", TASKS, "the task (or task=...)")
    ev.add_argument("--particles", type=_integer(1))
    ev.add_argument("--steps", type=_integer(1), help="steps per trajectory")
    ev.add_argument(
        "--max-trajectories",
        type=_integer(1),
        help="evaluate N trajectories evenly spread over the split (default: all)",
    )
    ev.add_argument("--batch-size", type=_integer(1))
    ev.add_argument(
        "--resample",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="systematic resampling every step (default: per task)",
    )
    ev.add_argument(
        "--sigma-t",
        type=_number(positive=False),
        help="transition noise on x, y, metres (default: per task)",
    )
    ev.add_argument(
        "--sigma-r-deg",
        type=_number(positive=False),
        help="transition noise on the heading, degrees (default: per task)",
    )
    _add_choice(ev, "--split", SPLITS, "default test")
    ev.add_argument("--seed", type=_integer(0))
    _add_choice(ev, "--device", DEVICES, "default auto")
    ev.add_argument("--out", type=_output(directory=True),
                    help="report directory (default runs/eval-TASK)")  # fmt: skip
    ev.add_argument("--json", action="store_true")
    ev.add_argument("--quiet", action="store_true")
    ev.set_defaults(func=_cmd_evaluate)


def _add_demo_and_bench(sub: Any) -> None:
    """The ``demo`` and ``bench`` subcommands."""
    demo = sub.add_parser(
        "demo", help="a shipped model localizing a robot in a house generated on the spot"
    )
    demo.add_argument("--out", default="demo", type=_output(directory=True),
                      help="output directory")  # fmt: skip
    demo.add_argument("--seed", type=_integer(0), default=0)
    _add_model_flag(
        demo,
        "a model file or a shipped name (default staged-rgb)",
        default="staged-rgb",
    )
    demo.add_argument("--particles", type=_integer(1), default=1000)
    demo.set_defaults(func=_cmd_demo)

    bench = sub.add_parser("bench", help="benchmarks of this machine (timings, not tests)")
    bench.add_argument("--json", action="store_true", help="one line of JSON")
    bench.add_argument("--quick", action="store_true", help="fewer repetitions")
    bench.add_argument(
        "--profile",
        action="store_true",
        help="also time each stage of the generation benchmark (in the JSON as "
        "generation.stages; a table on stderr without --json)",
    )
    from pfnets.bench import BENCHMARKS

    bench.add_argument(
        "--only",
        action="append",
        choices=BENCHMARKS,
        help="run only these benchmarks (repeatable)",
    )
    bench.set_defaults(func=_cmd_bench)


def _add_log_run_flags(parser: argparse.ArgumentParser) -> None:
    """The flags of a command that runs over a CARMEN log: ``--skip-bad-lines``,
    ``--json``, ``--quiet`` (``localize``, ``finetune``)."""
    parser.add_argument("--skip-bad-lines", action="store_true",
                        help="skip (and count) malformed log lines instead of failing")  # fmt: skip
    parser.add_argument("--json", action="store_true", help="one line of JSON")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def _add_real(sub: Any) -> None:
    """The real-robot subcommands: ``map build``, ``localize``, ``export``."""
    mp = sub.add_parser("map", help="occupancy maps (ROS map_server format) from robot logs")
    msub = mp.add_subparsers(dest="map_command", required=True)
    build = msub.add_parser("build", help="map a CARMEN log's scans at their (corrected) poses")
    build.add_argument("--log", required=True, help="a CARMEN log (plain or .gz)")
    build.add_argument("--out", required=True, type=_output(directory=False),
                       help="the map's YAML file (the image goes beside)")  # fmt: skip
    build.add_argument("--resolution", type=_number(positive=True), default=0.05,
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
    _add_model_flag(loc, "beam, likelihood-field (default), a model file or a shipped name",
                    default="likelihood-field")  # fmt: skip
    loc.add_argument(
        "--init",
        choices=("tracking", "global"),
        default="tracking",
        help="tracking: around the first scan's pose; global: uniform",
    )
    loc.add_argument("--particles", type=_integer(1), default=None,
                     help="K (default 2,000 tracking; 100,000 global, "
                          "thinned to 2,000 once the belief has gathered)")  # fmt: skip
    loc.add_argument("--beams", type=_integer(1), default=60,
                     help="use about this many beams of each scan (default 60)")  # fmt: skip
    loc.add_argument("--sigma-hit", type=_number(positive=True), default=None,
                     help="metres (default 0.1 tracking, 0.3 global)")  # fmt: skip
    loc.add_argument("--keep-on-map", type=_off_or(_number(positive=False)), default=0.3,
                     help="metres: particles farther from the map's free space get zero "
                          "weight (default 0.3; off: no such rule)")  # fmt: skip
    loc.add_argument("--motion-outliers", type=_share, default=0.05,
                     help="share of particles per scan that allow for gross odometry "
                          "errors (default 0.05; 0: none)")  # fmt: skip
    loc.add_argument("--relocalize", type=_off_or(_drop_scans), default=(60.0, 5),
                     help="DROP,SCANS: the likelihood field localizes globally afresh after "
                          "SCANS scans in a row DROP below its running log evidence (a "
                          "kidnap; default 60,5; off)")  # fmt: skip
    loc.add_argument("--recovery", action="store_true",
                     help="AMCL's random-particle injection (alpha_slow 0.001, "
                          "alpha_fast 0.1)")  # fmt: skip
    loc.add_argument("--sectors", type=_views, default=None,
                     help="a learned LIDAR model's views of the scan: auto (default: the "
                          "fewest of its field of view that tile the scan's), ahead, or "
                          "heading offsets in degrees, e.g. 60,0,-60")  # fmt: skip
    loc.add_argument("--score-from", type=_integer(0), default=None,
                     help="score from this scan on (default: 0, or for a model fine-tuned "
                          "on this log the first scan it was not trained on)")  # fmt: skip
    loc.add_argument("--seed", type=_integer(0), default=0)
    loc.add_argument("--out", default="runs/localize", type=_output(directory=True),
                     help="output directory")  # fmt: skip
    _add_log_run_flags(loc)
    loc.add_argument("overrides", nargs="*", metavar="key=value",
                     help="classical model settings, e.g. z_rand=0.1")  # fmt: skip
    loc.set_defaults(func=_cmd_localize)

    ft = sub.add_parser("finetune", help="fine-tune a LIDAR PF-net on the first part of a "
                        "CARMEN log with corrected poses")  # fmt: skip
    ft.add_argument("--map", required=True, help="a ROS map_server YAML")
    ft.add_argument("--log", required=True, help="a CARMEN log with corrected poses")
    _add_model_flag(ft, "a fast LIDAR PF-net file or shipped name (default staged-lidar-w)",
                    default="staged-lidar-w")  # fmt: skip
    ft.add_argument("--train-share", type=_share, default=0.3,
                    help="the first share of the scans trained on (default 0.3); "
                         "`pfnets localize` scores the rest")  # fmt: skip
    ft.add_argument("--steps", type=_integer(1), default=400, help="optimizer steps")
    ft.add_argument(
        "--sectors",
        type=_views,
        default=None,
        help="the views trained and read, as `pfnets localize --sectors`",
    )
    ft.add_argument(
        "--scales",
        type=_numbers,
        default=None,
        help="observation_scale candidates, chosen on the trained scans (default "
        "0.05,0.1,0.2,0.4,0.8)",
    )
    ft.add_argument("--seed", type=_integer(0), default=0)
    ft.add_argument("--out", default="runs/finetune", type=_output(directory=True),
                    help="output directory (model.pt, README.md)")  # fmt: skip
    _add_log_run_flags(ft)
    ft.set_defaults(func=_cmd_finetune)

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
    except OSError as e:  # a file that could not be read or written, named by the error
        where = f"{e.filename}: " if e.filename else ""
        print(f"pfnets: error: {where}{e.strerror or e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("pfnets: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
