"""The ``pfnets data`` command line: JSON summaries, figures, one-line errors."""

from __future__ import annotations

import json

import pytest

from pfnets.cli import main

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
