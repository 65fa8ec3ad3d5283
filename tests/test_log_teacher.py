"""Self-training (pfnets.robot.log_teacher): the classical filter's poses as the learned
filter's labels, with no corrected pose read; ``CarmenLog.with_poses``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from tests_support import carmen_head

from pfnets.cli import main
from pfnets.errors import ConfigError, LogFileError
from pfnets.io import OccupancyMap, read_carmen, read_ros_map, write_ros_map
from pfnets.robot.log_finetune import FinetuneConfig, finetune_log
from pfnets.robot.log_localization import LocalizeConfig
from pfnets.robot.log_teacher import TeacherConfig, teach

EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "radish"
SCANS = 40


@pytest.fixture(scope="module")
def aces(tmp_path_factory) -> Path:
    """ACES up to its 40th scan (and the ODOM lines before the 41st)."""
    dst = tmp_path_factory.mktemp("log") / "aces40.log"
    return carmen_head(EXAMPLES / "aces-corrected.log.gz", dst, SCANS)


@pytest.fixture(scope="module")
def grid(aces):
    """The ACES map cut to 6 m around the first 40 scans' poses (an eighth of its area:
    the learned model's feature volume over the whole map takes seconds)."""
    full = read_ros_map(EXAMPLES / "aces.yaml")
    poses = read_carmen(aces).poses()
    lo = np.floor((poses[:, :2].min(0) - 6.0 - full.origin) / full.resolution).astype(int)
    hi = np.ceil((poses[:, :2].max(0) + 6.0 - full.origin) / full.resolution).astype(int)
    lo, hi = np.maximum(lo, 0), np.minimum(hi, full.shape[::-1])
    cut = full.occupancy[lo[1] : hi[1], lo[0] : hi[0]]
    origin = tuple(float(o) for o in np.asarray(full.origin) + lo * full.resolution)
    return OccupancyMap(np.ascontiguousarray(cut), full.resolution, origin)


def test_with_poses_relabels_a_copy_and_none_hides_the_truth(aces):
    log = read_carmen(aces)
    assert log.corrected and log.relabelled is None
    blind = log.with_poses(None)
    assert not blind.corrected and np.isnan(blind.poses()).all()
    assert not blind.head(10).corrected  # a head keeps the relabelling
    np.testing.assert_array_equal(blind.motions(), log.motions())  # the odometry as read
    labels = log.poses() + 1.0
    moved = blind.with_poses(labels)
    assert moved.corrected and moved.head(5).corrected
    np.testing.assert_array_equal(moved.poses(), labels)
    assert not np.isnan(log.poses()).any()  # the log itself is unchanged
    with pytest.raises(LogFileError, match=r"with_poses: expected \(40, 3\), got \(3, 3\)"):
        log.with_poses(np.zeros((3, 3)))


def test_the_teacher_labels_within_centimetres_of_the_corrected_poses(aces, grid):
    """The likelihood field from a global start (K = 100,000) on ACES's first 40 scans:
    it settles within 3 scans; its settled labels lie within 0.1 m of the corrected poses
    on average (0.045 m is its tracking error over the whole log) and those before it
    settled are carried back by the odometry."""
    log = read_carmen(aces)
    labelled, keep, record = teach(log, grid, 40, progress=False)
    assert len(labelled.scans) == 40 == len(keep) and labelled.corrected
    assert record["first_settled_scan"] <= 3 and record["settled_scans"] >= 30
    error = np.hypot(*(labelled.poses() - log.poses()[:40])[:, :2].T)
    assert error[keep].mean() < 0.1
    assert error[: record["first_settled_scan"] + 1].max() < 0.3
    with pytest.raises(ConfigError, match="never settled on aces40.log's first 40 scans"):
        teach(log, grid, 40, TeacherConfig(max_spread=1e-6), progress=False)
    with pytest.raises(ConfigError, match="teacher: expected a classical filter"):
        TeacherConfig(model="staged-lidar-w")


def test_self_training_reads_no_corrected_pose(aces, grid):
    """The same log with its corrected poses moved 40 m gives the very same fine-tuned
    model and record: nothing of the run reads them (a read would move the labels, the
    scale choice's start or its reference)."""
    log = read_carmen(aces)
    moved = log.with_poses(log.poses() + np.array([40.0, -40.0, 1.0]))
    config = FinetuneConfig(train_share=0.5, steps=3, batch_size=4)
    localize = LocalizeConfig(particles=200)
    teacher = TeacherConfig(particles=20_000)
    runs = [
        finetune_log(
            "staged-lidar-w",
            x,
            grid,
            config,
            localize,
            scales=(0.1,),
            progress=False,
            teacher=teacher,
        )  # fmt: skip
        for x in (log, moved)
    ]
    (a, ra), (b, rb) = runs
    for k, v in a.state_dict().items():
        torch.testing.assert_close(b.state_dict()[k], v, rtol=0, atol=0)
    drop = ("seconds",)
    strip = lambda r: {k: v for k, v in r.items() if k not in drop}  # noqa: E731
    ra["teacher"].pop("ms_per_scan"), rb["teacher"].pop("ms_per_scan")
    assert strip(ra) == strip(rb)
    assert ra["trained_scans"] == ra["teacher"]["settled_scans"] <= ra["training_scans"] == 20
    assert np.isfinite(ra["loss_last"])
    # Without a teacher the corrected poses are the labels: the moved ones change the run.
    c, _ = finetune_log("staged-lidar-w", moved, grid, config, localize, scales=(0.1,),
                        progress=False)  # fmt: skip
    assert any(not torch.equal(c.state_dict()[k], v) for k, v in a.state_dict().items())


def test_cli_teacher_flags(aces, grid, tmp_path, capsys):
    write_ros_map(grid, tmp_path / "cut.yaml")
    args = ["finetune", "--map", str(tmp_path / "cut.yaml"), "--log", str(aces),
            "--out", str(tmp_path / "ft")]  # fmt: skip
    with pytest.raises(SystemExit):
        main([*args, "--teacher", "staged-lidar-w"])
    assert "--teacher" in capsys.readouterr().err
    assert main([*args, "--teacher-spread", "0.2"]) == 2
    assert "argument --teacher-spread:" in capsys.readouterr().err
    assert not (tmp_path / "ft").exists()
    assert main([*args, "--teacher", "likelihood-field", "--steps", "2", "--scales", "0.1",
                 "--train-share", "0.5", "--json", "--quiet"]) == 0  # fmt: skip
    record = json.loads(capsys.readouterr().out)
    assert record["teacher"]["model"] == "likelihood-field"
    assert (
        "self-trained: the likelihood-field filter's poses"
        in (tmp_path / "ft" / "README.md").read_text()
    )
