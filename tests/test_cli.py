"""The ``pfnets data`` command line: JSON summaries, figures, one-line errors."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

import pfnets
from pfnets.cli import build_parser, main

SMALL = [
    "train.houses=1",
    "train.trajectories=1",
    "train.steps=3",
    "valid.houses=0",
    "valid.trajectories=0",
    "test.houses=0",
    "test.trajectories=0",
]


def run(capsys, *argv):
    """Exit status, stdout and stderr of ``pfnets *argv`` (argparse errors exit too)."""
    try:
        code = main(list(argv))
    except SystemExit as e:
        code = e.code
    out, err = capsys.readouterr()
    return code, out, err


def test_generate_json_stats_and_show(tmp_path, capsys):
    out = tmp_path / "ds"
    code, stdout, _ = run(
        capsys,
        "data",
        "generate",
        "--preset",
        "tiny",
        "--out",
        str(out),
        "--seed",
        "1",
        "--json",
        "--quiet",
        *SMALL,
    )
    assert code == 0
    summary = json.loads(stdout.strip().splitlines()[-1])
    assert summary["steps"] == 3 and summary["steps_per_s"] > 0 and summary["units"] == 1

    code, stdout, _ = run(capsys, "data", "stats", str(out), "--json")
    stats = json.loads(stdout)
    assert code == 0 and stats["steps"] == 3
    assert stats["splits"]["train"]["mean_building_area_m2"] > 0
    assert "mean_room_area_m2" in stats["splits"]["train"]
    assert 0 <= stats["turn_share"] <= 1 and stats["mean_path_area_m2"] >= 0
    assert "near_wall_share_1m" in stats["splits"]["train"]

    code, stdout, _ = run(capsys, "data", "stats", str(out))
    assert code == 0 and stdout.startswith("| split |")

    png = tmp_path / "house.png"
    code, _, _ = run(capsys, "data", "show", str(out), "--out", str(png))
    assert code == 0 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--preset", "huge"], "--preset"),
        (["--preset", "tiny", "--workers", "-2"], "--workers"),
        (["--preset", "tiny", "--seed", "-1"], "--seed"),
        (["--preset", "tiny", "--shard", "3/2"], "--shard"),
        (["--preset", "tiny", "sensors=rgb,sonar"], "sensors"),
        (["--preset", "tiny", "train.houses=-1"], "houses"),
        (["--preset", "tiny", "train.steps=many"], "train.steps"),
        (["--preset", "tiny", "train.colour=red"], "train.colour"),
    ],
)
def test_bad_input_is_one_line_naming_the_flag(tmp_path, capsys, argv, needle):
    code, _, err = run(capsys, "data", "generate", "--out", str(tmp_path / "x"), *argv)
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and needle in err
    assert not (tmp_path / "x" / "train").exists()  # nothing was written


def test_stats_and_show_of_missing_directory(tmp_path, capsys):
    code, _, err = run(capsys, "data", "stats", str(tmp_path / "nope"))
    assert code == 2 and "nope" in err
    code, _, err = run(capsys, "data", "show", str(tmp_path), "--out", str(tmp_path / "a.png"))
    assert code == 2 and "no house files" in err


# ------------------------------------------------- bad input: output paths, counts


def one_line(err: str) -> str:
    """The error output, asserted to be exactly one line."""
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    return lines[0]


#: Every command with an --out, the other arguments it requires, and whether --out is a file.
OUT_COMMANDS = [
    (["data", "generate", "--preset", "tiny"], False),
    (["data", "show", "DIR"], True),
    (["train"], False),
    (["evaluate", "--model", "staged-rgb", "--data", "DIR", "--task", "tracking"], False),
    (["localize", "--map", "m.yaml", "--log", "run.log"], False),
    (["map", "build", "--log", "run.log"], True),
    (["demo"], False),
    (["export", "--model", "model.pt"], True),
]


@pytest.mark.parametrize(
    ("argv", "is_file"), OUT_COMMANDS, ids=[" ".join(a[:2]) for a, _ in OUT_COMMANDS]
)
def test_an_output_that_cannot_be_created_is_one_line(tmp_path, capsys, argv, is_file):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a directory")
    out = blocker / ("x.png" if is_file else "x")  # below a file: can never be created
    argv = [str(tmp_path) if a == "DIR" else a for a in argv]
    code, stdout, err = run(capsys, *argv, "--out", str(out))
    line = one_line(err)
    assert code == 2 and "--out" in line and str(out) in line and "not a directory" in line
    assert stdout == ""


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="needs Linux's /proc")
def test_generate_into_proc_is_one_line_not_a_traceback(tmp_path, capsys):
    code, _, err = run(capsys, "data", "generate", "--preset", "tiny", "--out", "/proc/x")
    line = one_line(err)
    assert code == 2 and line.startswith("pfnets data generate: error: argument --out: /proc/x")


def test_an_output_directory_that_is_a_file_is_refused(tmp_path, capsys):
    target = tmp_path / "ds"
    target.write_text("")
    code, _, err = run(capsys, "data", "generate", "--preset", "tiny", "--out", str(target))
    assert code == 2 and "is not a directory" in one_line(err)


#: ``pfnets evaluate`` with a shipped model, as the count flags below take it.
EVALUATE = ["evaluate", "--model", "staged-rgb", "--data", "DIR"]

#: Every count flag, the arguments its command requires, and its least value.
COUNT_FLAGS = [
    (["data", "generate", "--preset", "tiny", "--out", "OUT"], "--workers", 1),
    (["data", "generate", "--preset", "tiny", "--out", "OUT"], "--seed", 0),
    (["data", "show", "DIR", "--out", "OUT.png"], "--index", 0),
    ([*EVALUATE, "--task", "tracking"], "--particles", 1),
    ([*EVALUATE, "--task", "tracking"], "--steps", 1),
    (EVALUATE, "--max-trajectories", 1),
    (EVALUATE, "--batch-size", 1),
    (EVALUATE, "--seed", 0),
    (["demo", "--out", "OUT"], "--particles", 1),
    (["demo", "--out", "OUT"], "--seed", 0),
    (["localize", "--map", "m.yaml", "--log", "run.log"], "--particles", 1),
    (["localize", "--map", "m.yaml", "--log", "run.log"], "--beams", 1),
    (["localize", "--map", "m.yaml", "--log", "run.log"], "--seed", 0),
]


@pytest.mark.parametrize(
    ("argv", "flag", "least"), COUNT_FLAGS, ids=[f"{a[0]} {f}" for a, f, _ in COUNT_FLAGS]
)
@pytest.mark.parametrize("below", [1, 6])
def test_a_count_below_its_least_names_the_flag_once(tmp_path, capsys, argv, flag, least, below):
    argv = [str(tmp_path / a) if a.startswith("OUT") else a for a in argv]
    argv = [str(tmp_path) if a == "DIR" else a for a in argv]
    value = least - below  # just below (0 for a count >= 1), and well below
    code, _, err = run(capsys, *argv, flag, str(value))
    line = one_line(err)
    assert code == 2 and line.count(flag) == 1 and f"argument {flag}:" in line
    assert f">= {least}, got {value}" in line


@pytest.mark.parametrize(
    ("argv", "flag"),
    [
        (["map", "build", "--log", "run.log", "--out", "OUT.yaml"], "--resolution"),
        (["localize", "--map", "m.yaml", "--log", "run.log"], "--sigma-hit"),
    ],
)
def test_a_length_must_be_positive(tmp_path, capsys, argv, flag):
    argv = [str(tmp_path / a) if a.startswith("OUT") else a for a in argv]
    code, _, err = run(capsys, *argv, flag, "0")
    line = one_line(err)
    assert code == 2 and line.count(flag) == 1 and "> 0, got 0.0" in line


@pytest.mark.parametrize("flag", ["--sigma-t", "--sigma-r-deg"])
def test_a_noise_must_not_be_negative(tmp_path, capsys, flag):
    argv = ["evaluate", "--model", "staged-rgb", "--data", str(tmp_path), "--task", "one-room"]
    code, _, err = run(capsys, *argv, flag, "-0.5")
    line = one_line(err)
    assert code == 2 and line.count(flag) == 1 and ">= 0, got -0.5" in line


# ------------------------------------------------------------------ pybullet banner


def test_no_pybullet_banner_on_the_command_line(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(Path(pfnets.__file__).parents[1])}  # this pfnets
    done = subprocess.run(
        [sys.executable, "-m", "pfnets.cli", "data", "generate", "--preset", "tiny",
         "--out", str(tmp_path / "ds"), "--quiet", "--json", *SMALL],
        env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "pybullet build time" not in done.stdout + done.stderr
    assert json.loads(done.stdout)["steps"] == 3  # the JSON summary is the only output


# ------------------------------------------------ choices and names from their owners


def _subparser(path: list[str]) -> argparse.ArgumentParser:
    parser = build_parser()
    for name in path:
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        parser = sub.choices[name]
    return parser


def _option(path: list[str], flag: str) -> argparse.Action:
    return next(a for a in _subparser(path)._actions if flag in a.option_strings)


def test_choices_come_from_the_modules_that_own_them(capsys, monkeypatch):
    from pfnets.data.beliefs import TASKS
    from pfnets.data.config import PRESETS, SPLITS
    from pfnets.localization import built_kinds
    from pfnets.runtime import DEVICES
    from pfnets.shipped import shipped_models, shipped_names

    assert tuple(_option(["evaluate"], "--task").choices) == TASKS
    assert tuple(_option(["evaluate"], "--split").choices) == SPLITS
    assert tuple(_option(["data", "show"], "--split").choices) == SPLITS
    assert tuple(_option(["evaluate"], "--device").choices) == DEVICES
    assert tuple(_option(["data", "generate"], "--preset").choices) == tuple(PRESETS)
    monkeypatch.setenv("COLUMNS", "1000")  # help on one line per flag: no wrapped names
    laser = [n for n, m in shipped_models().items() if m.sensors in (("lidar",), ("lidar_w",))]
    exportable: list[str] = []  # none shipped: docs/export.md says why
    accepted = {"evaluate": shipped_names(), "demo": shipped_names(), "localize": laser,
                "finetune": laser, "export": exportable}  # fmt: skip
    assert laser  # the listing is checked on some names, not only on none
    for path, names in accepted.items():
        model_help = next(line for line in _subparser([path]).format_help().splitlines()
                          if "--model" in line and "shipped" in line)  # fmt: skip
        assert model_help.endswith("shipped: " + (", ".join(names) or "none")), model_help
    assert "(beam, likelihood-field)" in _subparser(["localize"]).format_help()
    assert ", ".join(built_kinds()) in _subparser(["evaluate"]).format_help()
    code, _, err = run(
        capsys, "evaluate", "--model", "staged-rgb", "--data", "d", "--task", "global"
    )
    assert code == 2 and all(repr(t) in err for t in TASKS)


def test_building_the_parser_imports_neither_torch_nor_numba():
    script = (
        "import sys\nfrom pfnets.cli import build_parser\nbuild_parser()\n"
        "print(sorted(m for m in ('torch', 'numba', 'pybullet') if m in sys.modules))\n"
    )
    env = {**os.environ, "PYTHONPATH": str(Path(pfnets.__file__).parents[1])}
    done = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True)
    assert done.returncode == 0 and done.stdout.strip() == "[]", done.stdout + done.stderr


# ------------------------------------------------------- evaluate: key=value overrides


def _metrics(capsys, *argv):
    code, stdout, err = run(capsys, "evaluate", "--quiet", "--json", *argv)
    assert code == 0, err
    return json.loads(stdout)


def test_evaluate_takes_key_value_of_evalconfig(tiny_dataset, tmp_path, capsys):
    data = ["--model", "beam", "--data", str(tiny_dataset)]
    flags = _metrics(capsys, *data, "--task", "one-room", "--particles", "20", "--steps", "4",
                     "--max-trajectories", "1", "--sigma-t", "0.02", "--sensor", "lidar",
                     "--out", str(tmp_path / "a"), "sigma_hit=1.2", "combine=amcl")  # fmt: skip
    keys = _metrics(capsys, *data, "task=one-room", "particles=20", "steps=4",
                    "max_trajectories=1", "sigma_t=0.02", "sensor=lidar", "sigma_hit=1.2",
                    "combine=amcl", "--out", str(tmp_path / "b"))  # fmt: skip
    assert keys["config"] == flags["config"]
    assert keys["config"]["particles"] == 20 and keys["config"]["force_noise"] is True
    assert keys["model_config"] == flags["model_config"]
    assert keys["model_config"]["sigma_hit"] == 1.2 and keys["model_config"]["sensor"] == "lidar"
    assert keys["rmse_cm"] == flags["rmse_cm"]
    # key=value applies after the flags; a trained model takes EvalConfig keys too.
    later = _metrics(capsys, "--model", "staged-rgb", "--data", str(tiny_dataset),
                     "--task", "tracking", "--particles", "50", "particles=5", "steps=2",
                     "batch_size=1", "--out", str(tmp_path / "c"))  # fmt: skip
    assert (later["config"]["particles"], later["config"]["batch_size"]) == (5, 1)


@pytest.mark.parametrize(
    ("extra", "needles"),
    [
        (["colour=red"], ["'colour'", "EvalConfig", "ClassicalConfig", "particles", "sigma_hit"]),
        (["task=tracking", "particles=many"], ["particles", "integer"]),
        (["task=global"], ["--task", "global"]),
    ],
)
def test_evaluate_bad_keys_are_one_line(tiny_dataset, capsys, extra, needles):
    code, _, err = run(capsys, "evaluate", "--model", "beam", "--data", str(tiny_dataset), *extra)
    line = one_line(err)
    assert code == 2 and all(n in line for n in needles), line


def test_evaluate_needs_a_task(tiny_dataset, capsys):
    code, _, err = run(capsys, "evaluate", "--model", "beam", "--data", str(tiny_dataset))
    assert code == 2 and "--task" in one_line(err) and "tracking" in err
