"""Bad input to the ``pfnets`` command, tried as a new user would (issue 30): each ends in
one line, ``pfnets CMD: error: ...`` naming the flag, file or key, before any work; and
the help says what each flag takes and its default."""

from __future__ import annotations

import argparse
import json
import re
import subprocess
from collections.abc import Callable
from pathlib import Path

import pytest
import torch
from test_cli import _subparser, one_line, run

import pfnets
from pfnets.cli import build_parser
from pfnets.data.config import PRESETS
from pfnets.export import export_main
from pfnets.localization import build_pfnet, save_model
from pfnets.localization.model import write_model_index
from pfnets.shipped import card_generation, card_metrics, shipped_models, shipped_summary

ROOT = Path(__file__).resolve().parents[1]


# ----------------------------------------------------------------- one error form


@pytest.mark.parametrize(
    ("argv", "start"),
    [
        # argparse's own check, a library check of a flag's value, a key=value item
        (["evaluate", "--model", "rgb", "--data", "d", "--particles", "0"],
         "pfnets evaluate: error: argument --particles: "),
        (["train", "--out", "OUT", "--resume"],
         "pfnets train: error: argument --resume: no checkpoint at"),
        (["train", "--out", "OUT", "particles=0"], "pfnets train: error: particles: "),
        (["map", "build", "--log", "run.log", "--out", "OUT.yaml", "--resolution", "1e-6"],
         "pfnets map build: error: argument --resolution: "),
        (["data", "generate", "--preset", "tiny", "--out", "OUT", "--shard", "3/2"],
         "pfnets data generate: error: argument --shard: "),
        (["evaluate", "--model", "nope", "--data", "d", "--task", "tracking"],
         "pfnets evaluate: error: argument --model: 'nope' is neither"),
    ],
)  # fmt: skip
def test_every_error_names_its_command_and_flag(tmp_path, capsys, argv, start):
    argv = [str(tmp_path / a) if a.startswith("OUT") else a for a in argv]
    code, _, err = run(capsys, *argv)
    line = one_line(err)
    assert code == 2 and line.startswith(start), line
    assert not line.startswith("pfnets: error") and "config: " not in line


def test_a_nested_key_is_named_as_the_key_not_as_another_commands_flag(tmp_path, capsys):
    code, _, err = run(capsys, "train", "--out", str(tmp_path / "r"), "model.sensor=sonar")
    line = one_line(err)
    assert code == 2 and line.startswith("pfnets train: error: model: unknown sensor 'sonar'")
    assert "--model" not in line


# ------------------------------------------------------------------------- train


def test_train_into_an_existing_run_needs_resume_and_writes_nothing(tmp_path, capsys):
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "config.json").write_text('{"kind": "pfnet-frames"}\n')
    before = sorted(p.name for p in run_dir.iterdir())
    code, _, err = run(capsys, "train", "--out", str(run_dir), "--data", str(tmp_path / "none"))
    line = one_line(err)
    assert code == 2 and "argument --out:" in line and "--resume" in line
    assert (run_dir / "config.json").read_text() == '{"kind": "pfnet-frames"}\n'
    assert sorted(p.name for p in run_dir.iterdir()) == before


# ------------------------------------------------------------------ model files


def _written(name: str, content: bytes) -> Callable[[Path], Path]:
    def write(folder: Path) -> Path:
        (folder / name).write_bytes(content)
        return folder / name

    return write


def _script_file(folder: Path) -> Path:
    path = folder / "model.pt"
    torch.jit.script(torch.nn.Linear(2, 2)).save(str(path))
    return path


@pytest.mark.parametrize(
    ("make", "what"),
    [
        (_written("model.pt", b""), "an empty file"),
        (_written("model.pt", b"hello, world\n"), "a text file"),
        (_script_file, "a TorchScript export"),
        # An ONNX ModelProto begins with its IR version, then its producer.
        (_written("model.onnx", b"\x08\n\x12\x07pytorch\x1a\x06"), "an ONNX export"),
    ],
    ids=["empty", "text", "torchscript", "onnx"],
)
@pytest.mark.parametrize("command", ["evaluate", "export", "demo"])
def test_a_file_that_is_no_model_is_one_clear_line(tmp_path, capsys, make, what, command):
    path = make(tmp_path)
    argv = {
        "evaluate": ["evaluate", "--data", str(tmp_path), "--task", "tracking"],
        "export": ["export", "--out", str(tmp_path / "x.pt")],
        "demo": ["demo", "--out", str(tmp_path / "demo")],
    }[command]
    code, _, err = run(capsys, *argv, "--model", str(path))
    line = one_line(err)
    assert code == 2 and line.startswith(f"pfnets {command}: error: {path}: ")
    assert f"not a readable model file ({what}" in line and "weights_only" not in line
    assert not (tmp_path / "demo").exists() and not (tmp_path / "x.pt").exists()


# ------------------------------------------------------------------------- export


def test_export_out_is_checked_before_the_work(tmp_path, capsys):
    model = str(save_model(tmp_path / "model.pt", build_pfnet(sensor="rgb")))  # exportable
    code, _, err = run(capsys, "export", "--model", model, "--out", str(tmp_path))
    assert code == 2 and "argument --out:" in one_line(err) and "is a directory" in err
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    code, _, err = run(capsys, "export", "--model", model, "--out", str(blocker / "rgb.pt"))
    assert code == 2 and "argument --out:" in one_line(err) and "not a directory" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a-file", "model.pt"]


def test_export_help_lists_the_models_export_takes_and_refuses_the_others(tmp_path, monkeypatch):
    listed = {a.dest: a for a in _subparser(["export"])._actions}["model"].shipped
    assert list(listed) == []  # no shipped model is exportable (docs/export.md says why)
    out = tmp_path / "out"
    out.mkdir()
    for name in shipped_models():
        with pytest.raises(ValueError, match="^model: "):
            export_main(name, str(out / f"{name}.pt"))
    assert list(out.iterdir()) == []
    # A package folder that ships an exportable PF-net beside ones export refuses (a LIDAR
    # scan; an observation_scale other than 1): the help lists that one, export takes it.
    folder = tmp_path / "models"
    folder.mkdir()
    fast = {"map_features": "global", "observation_width": 0.25}
    save_model(folder / "camera.pt", build_pfnet(sensor="rgb", **fast))
    save_model(folder / "scan.pt", build_pfnet(sensor="lidar_w", **fast))
    save_model(folder / "scaled.pt", build_pfnet(sensor="depth", observation_scale=0.5, **fast))
    write_model_index(folder)
    monkeypatch.setattr("pfnets.shipped.shipped_dir", lambda: folder)
    assert list(type(listed)(listed.load)) == ["camera"]  # a fresh listing: read now
    for name in ("scan", "scaled"):
        with pytest.raises(ValueError, match="^model: "):
            export_main(name, str(out / f"{name}.pt"))
    summary = export_main("camera", str(out / "camera.pt"))
    assert summary["variant"] == "fast" and summary["sensor"] == "rgb"
    assert sorted(p.name for p in out.iterdir()) == ["camera.pt", "camera.pt.json"]


# -------------------------------------------------------------- map, finetune


@pytest.mark.parametrize("resolution", ["1e-6", "0.002", "1000"])
def test_map_resolution_is_bounded(tmp_path, capsys, resolution):
    code, _, err = run(capsys, "map", "build", "--log", str(tmp_path / "run.log"), "--out",
                       str(tmp_path / "m.yaml"), "--resolution", resolution)  # fmt: skip
    line = one_line(err)
    assert code == 2 and "argument --resolution: expected 0.01 to 1.0 metres per pixel" in line


@pytest.mark.parametrize("share", ["0", "1", "1.5"])
def test_train_share_is_one_check(tmp_path, capsys, share):
    code, _, err = run(capsys, "finetune", "--map", str(tmp_path / "m.yaml"), "--log",
                       str(tmp_path / "run.log"), "--train-share", share)  # fmt: skip
    line = one_line(err)
    assert (
        code == 2
        and f"argument --train-share: expected a share in (0, 1), got {float(share)}" in line
    )


# ------------------------------------------------------------------------- evaluate


def test_steps_past_the_trajectories_are_clipped_and_said(tiny_dataset, tmp_path, capsys):
    argv = ["evaluate", "--model", "odometry-nf", "--data", str(tiny_dataset), "--task",
            "one-room", "--particles", "5", "--steps", "500", "--max-trajectories",
            "1"]  # fmt: skip
    code, out, err = run(capsys, *argv, "--quiet", "--out", str(tmp_path / "e"))
    assert code == 0, err
    metrics = json.loads((tmp_path / "e" / "metrics.json").read_text())
    assert metrics["steps"] == 8 and metrics["config"]["steps"] == 8
    assert metrics["steps_asked"] == 500 and "500 steps asked, the trajectories have 8" in out


# ----------------------------------------------------------------------------- help


def _leaves(parser: argparse.ArgumentParser = None, path=()):
    parser = parser or build_parser()
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        yield " ".join(path), parser
    for sub in subs:
        for name, child in sub.choices.items():
            yield from _leaves(child, (*path, name))


def test_every_flag_has_help_and_every_optional_value_its_default(monkeypatch):
    monkeypatch.setenv("COLUMNS", "1000")
    missing = []
    for name, parser in _leaves():
        text = parser.format_help()  # every lazily read name and default resolves
        for action in parser._actions:
            if not action.option_strings or action.dest == "help":
                continue
            takes_value = action.nargs != 0 and not isinstance(action, argparse._StoreTrueAction)
            if not action.help or (
                takes_value and not action.required and "(default" not in action.help
            ):
                missing.append(f"{name} {action.option_strings[0]}")
        assert "%(" not in text, name
    assert missing == []


def test_help_reads_defaults_from_the_library(monkeypatch):
    monkeypatch.setenv("COLUMNS", "1000")
    localize = _subparser(["localize"]).format_help()
    assert "K (default 2000 tracking; 100000 global, thinned to 2000 once" in localize
    assert "(default 60,5)" in localize and "(0.001, 0.1)" in localize
    evaluate = _subparser(["evaluate"]).format_help()
    assert (
        "K (default per task: tracking 300, one-room 1000, two-rooms 1000, all-rooms 3000)"
        in evaluate
    )
    assert "trajectories filtered at once (default 8)" in evaluate
    generate = _subparser(["data", "generate"]).format_help()
    assert "(default 0/1)" in generate and "processes (default 1)" in generate


def test_version_and_models(capsys):
    code, out, _ = run(capsys, "--version")
    assert code == 0 and out.strip() == f"pfnets {pfnets.__version__}"
    code, out, _ = run(capsys, "models")
    lines = out.splitlines()
    assert code == 0 and lines[0].split()[:4] == ["name", "kind", "sensor", "generation"]
    rows = {line.split()[0]: line.split() for line in lines[1:]}
    assert set(rows) == set(shipped_models())
    assert rows["staged-lidar-w"][1:6] == ["pfnet-fast", "lidar_w", "gen5", "28.8", "89.8"]
    assert rows["staged-rgb"][1:6] == ["pfnet-fast", "rgb", "gen5", "37.9", "89.4"]
    code, out, _ = run(capsys, "models", "--json")
    assert code == 0 and json.loads(out) == shipped_summary()


def test_model_cards_give_generation_and_figures():
    # The card of `depth`, shipped until the gen5 models replaced it (results/: history).
    text = (ROOT / "results" / "depth" / "model-card.md").read_text()
    assert card_generation(text) == "gen1"  # the training data's, not the test data's gen2
    figures = card_metrics(text)
    assert figures["tracking"]["rmse_cm"] == 53.4 and figures["one-room"]["success_percent"] == 50.0
    assert figures["one-room"]["odometry_nf_rmse_cm"] == 509.7
    assert card_metrics("no table here") == {} and card_generation("") is None


# ---------------------------------------------------------------------- the docs


def test_the_docs_preset_table_counts_the_presets_steps():
    text = (ROOT / "docs" / "commands.md").read_text()
    for name, config in PRESETS.items():
        row = re.search(rf"^\| `{name}`.*\| ([\d,]+) \|$", text, flags=re.M)
        steps = sum(s.trajectories * s.steps for s in (config.train, config.valid, config.test))
        assert row and int(row.group(1).replace(",", "")) == steps, name


def test_the_demo_folder_is_ignored_by_git():
    done = subprocess.run(["git", "check-ignore", "-q", "demo/house.png"], cwd=ROOT)
    assert done.returncode == 0
