"""The renderer's shortcuts change no pixel; the generator's stage timings; a torch-free worker."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

import pfnets.world.scene as scene_module
from pfnets.data.config import SplitConfig, preset
from pfnets.data.generate import generate_unit, plan_units
from pfnets.errors import ConfigError
from pfnets.timing import StageTimes, timed
from pfnets.world.floorplan import generate_house
from pfnets.world.house_maps import FreeSpace
from pfnets.world.scene import HouseScene, covered_faces
from pfnets.world.sensors import SensorConfig, Sensors


def test_leaving_out_faces_no_camera_sees_changes_no_pixel(monkeypatch) -> None:
    # A furnished house: the scene for cameras at 1.2 m (tops above it, bottoms below it
    # and faces against walls or furniture left out; the rooms' pieces out of view
    # hidden) against every face built and shown.
    from pfnets.world.bullet import pybullet

    plan = generate_house(1002)
    assert plan.furniture and plan.details
    free = FreeSpace.from_plan(plan)
    rng = np.random.default_rng(3)
    poses = np.c_[free.sample(rng, 16), rng.uniform(-np.pi, np.pi, 16)]
    # One spot turned full circle in 30-degree steps: pieces hidden, then shown again.
    turn = np.linspace(0.0, 2 * np.pi, 13)
    poses = np.concatenate([poses, np.c_[np.repeat(poses[:1, :2], 13, 0), turn]])
    config = SensorConfig()
    hidden_counts = []

    def render(eye_height: float | None) -> list[tuple[np.ndarray, ...]]:
        frames = []
        with HouseScene(plan, eye_height=eye_height) as scene:
            s = Sensors(scene, config)
            for p in poses:
                frames.append((*s.camera(p), s.lidar(p), s.lidar(p, walls_only=True)))
                shapes = [
                    pybullet.getVisualShapeData(b, physicsClientId=scene.client)[0]
                    for b in range(pybullet.getNumBodies(physicsClientId=scene.client))
                ]
                hidden_counts.append(sum(shape[7][3] == 0 for shape in shapes))
        return frames

    culled = render(config.camera_height)
    assert min(hidden_counts) < max(hidden_counts)  # pieces were hidden and shown
    monkeypatch.setattr(scene_module, "covered_faces", lambda b, o, s: np.zeros((len(b), 6), bool))
    every_face = render(None)
    for frame_a, frame_b in zip(culled, every_face, strict=True):
        for a, b in zip(frame_a, frame_b, strict=True):  # RGB, depth, LIDAR, LIDAR-W
            np.testing.assert_array_equal(a, b)


def test_covered_faces_exact_cover_by_several_occluders() -> None:
    # A 1 x 1 x 1 box at the origin; its +x face (x = 1) is covered by two occluders that
    # meet at y = 0.5, its -x face by one with a 1 cm gap, its +y face by one too thin.
    box = np.array([[[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]]])
    occluders = np.array(
        [
            [[1.0, -0.1, 0.0], [1.2, 0.5, 1.0]],
            [[1.0, 0.5, 0.0], [1.2, 1.1, 1.0]],  # with the first: the whole +x face
            [[-0.2, 0.0, 0.0], [0.0, 0.99, 1.0]],  # -x face but for y in (0.99, 1)
            [[0.0, 1.0, 0.0], [1.0, 1.0005, 1.0]],  # less than 1 mm deep
            [[0.0, 0.0, -0.5], [1.0, 1.0, 0.0]],  # under the bottom face
        ]
    )
    faces = covered_faces(box, occluders, np.array([-1]))
    # face order -y, +y, -x, +x, +z, -z
    assert faces.tolist() == [[False, False, False, True, False, True]]
    # A box is never its own occluder.
    assert not covered_faces(box, box.copy(), np.array([0])).any()


def test_sensors_refuse_a_scene_built_for_another_eye_height(room_plan) -> None:
    with HouseScene(room_plan, eye_height=1.0) as scene:
        with pytest.raises(ConfigError, match="camera_height"):
            Sensors(scene, SensorConfig(camera_height=1.2))
        Sensors(scene, SensorConfig(camera_height=1.0))


def test_stage_times_sum_each_stage() -> None:
    times = StageTimes()
    for _ in range(3):
        with timed(times, "a"):
            pass
    times.merge({"a": 1.0, "b": 2.0})
    assert list(times.seconds) == ["a", "b"]
    assert 1.0 <= times.seconds["a"] < 1.1 and times.seconds["b"] == 2.0
    with timed(None, "a"):  # timing off: nothing collected anywhere
        pass


def test_generate_unit_times_its_stages_and_writes_the_same_arrays(tmp_path) -> None:
    import h5py

    config = replace(
        preset("tiny"),
        train=SplitConfig(1, 2, 3),
        valid=SplitConfig(0, 0, 1),
        test=SplitConfig(0, 0, 1),
    )
    unit = plan_units(config)[0]
    times = StageTimes()
    assert generate_unit(config, 5, unit, tmp_path / "timed", times) == 6
    assert generate_unit(config, 5, unit, tmp_path / "plain") == 6
    stages = {"house", "maps", "scene", "trajectories", "room lookup", "render", "lidar"}
    assert set(times.seconds) == stages | {"writing"}
    assert all(s > 0 for s in times.seconds.values())
    paths = [next((tmp_path / d).rglob("*.h5")) for d in ("timed", "plain")]
    with h5py.File(paths[0]) as a, h5py.File(paths[1]) as b:
        for key in ("rgb", "depth", "lidar", "poses"):
            np.testing.assert_array_equal(a[key][()], b[key][()])


def test_bench_generation_profile_shares() -> None:
    from pfnets.bench.generation import bench_generation

    result = bench_generation(houses=1, trajectories_per_house=1, steps=2, workers=1, profile=True)
    stages = result["stages"]
    assert {"render", "lidar", "writing", "other"} <= set(stages)
    assert sum(row["share"] for row in stages.values()) == pytest.approx(1.0, abs=0.01)


def test_generator_imports_no_torch() -> None:
    # Generation's worker processes import only this module's dependencies.
    code = "import sys, pfnets.data.generate; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_data_package_names_resolve() -> None:
    import pfnets.data

    for name in pfnets.data.__all__:
        assert getattr(pfnets.data, name) is not None
    with pytest.raises(AttributeError, match="no_such_name"):
        _ = pfnets.data.no_such_name  # type: ignore[attr-defined]


def test_camera_room_lookup_is_room_at() -> None:
    # The camera's light: its fast room lookup answers as room_at(nearest=True), in rooms,
    # doors and walls alike.
    from pfnets.world.house_maps import room_at

    plan = generate_house(1002)
    lo = np.array([min(r.x0 for r in plan.outline), min(r.y0 for r in plan.outline)])
    hi = np.array([max(r.x1 for r in plan.outline), max(r.y1 for r in plan.outline)])
    points = np.random.default_rng(4).uniform(lo, hi, (400, 2))
    points = np.concatenate([points, [[w.rect.x0, w.rect.y0] for w in plan.walls]])
    with HouseScene(plan, furniture=False) as scene:
        s = Sensors(scene)
        fast = [s._room_of(float(x), float(y)) for x, y in points]
    assert fast == room_at(plan, points, nearest=True).tolist()
    assert -1 not in fast and len(set(fast)) == len(plan.rooms)
