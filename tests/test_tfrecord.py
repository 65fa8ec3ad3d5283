"""The TFRecord reader of the authors' House3D files: CRC-32C, framing, the Example codec,
the conversion of their conventions to pfnets' items, and the ``tfrecord`` extra."""

from __future__ import annotations

import hashlib
import math
import struct
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from pfnets.data import Dataset, open_dataset
from pfnets.data.dataset import collate_trajectories
from pfnets.data.example import decode_example, encode_example
from pfnets.data.files import DatasetError
from pfnets.data.house3d import house3d_example
from pfnets.data.records import crc32c, index_tfrecord, iter_tfrecord, masked_crc32c, write_tfrecord
from pfnets.data.tfrecord import TFRecordTrajectoryDataset
from pfnets.errors import ConfigError
from pfnets.geometry import compose, relative

RES = 0.02
T = 6
# Room ids of the test maps, in the authors' [x, y] layout: x < 20 is room 3; x >= 20 is
# room 7 below y = 15 and room 9 above, so a wrong transposition changes the answer.
ROOM_LEFT, ROOM_LOW, ROOM_HIGH = 3, 7, 9


def authors_maps(nx: int, ny: int) -> dict[str, np.ndarray]:
    """Maps in the authors' layout (indexed [x, y]): a wall border, a wall pixel at
    (x=10, y=20), grey pixels either side of half scale, a door at (25, 5), room types
    (bit 0 at x < 22, bit 2 at x >= 18, bit 8 everywhere) and room ids."""
    wall = np.zeros((nx, ny), np.uint8)
    wall[[0, -1], :] = 255
    wall[:, [0, -1]] = 255
    wall[10, 20] = 255
    wall[12, 3] = 100  # below half scale: free
    wall[13, 3] = 200  # above: wall
    door = np.zeros((nx, ny), np.uint8)
    door[25, 5] = 255
    x = np.arange(nx)[:, None]
    y = np.arange(ny)[None, :]
    roomtype = np.zeros((nx, ny), np.uint16)
    roomtype |= np.where(x < 22, 1, 0).astype(np.uint16)
    roomtype |= np.where(x >= 18, 4, 0).astype(np.uint16)
    roomtype |= np.uint16(256)  # the 9th bit the authors' reader unpacks; not a pfnets channel
    roomid = np.where(x < 20, ROOM_LEFT, np.where(y < 15, ROOM_LOW, ROOM_HIGH)).astype(np.uint8)
    roomid = np.broadcast_to(roomid, (nx, ny)).copy()
    return {"map_wall": wall, "map_door": door, "map_roomtype": roomtype, "map_roomid": roomid}


def authors_states(start: tuple[float, float, float], seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(T, 3) states in pixels and radians and their robot-frame odometry (last row 0)."""
    rng = np.random.default_rng(seed)
    states = [np.array(start, np.float64)]
    for _ in range(T - 1):
        motion = np.array([rng.uniform(0.5, 2.0), rng.uniform(-0.3, 0.3), rng.uniform(-0.5, 0.5)])
        states.append(compose(states[-1], motion))
    states = np.stack(states)
    states[2, 2] += 2 * math.pi  # an unwrapped heading (> pi) in the file
    odometry = np.zeros_like(states)
    odometry[:-1] = relative(states[:-1], states[1:])
    return states.astype(np.float32), odometry.astype(np.float32)


def frames(size: int, seed: int, depth_dtype: type = np.uint16):
    rgb = np.zeros((T, size, size, 3), np.uint8)
    rgb[:, :, :, 1] = 50
    rgb[:, :, :, 2] = 200
    for t in range(T):
        rgb[t, :, :, 0] = 10 * t + seed
    depth = np.stack([np.full((size, size), 30 + t + seed, depth_dtype) for t in range(T)])
    return rgb, depth


# (map size X x Y, start pose in pixels, frame size, depth dtype) of the three trajectories;
# the third, in a second file, has a 50 x 24 map and 112-pixel frames to resize.
TRAJECTORIES = [
    ((40, 30), (5.2, 7.9, 0.3), 56, np.uint16),
    ((40, 30), (30.4, 20.6, -2.0), 56, np.uint8),
    ((50, 24), (24.0, 4.0, 1.0), 112, np.uint16),
]


def record(k: int, drop: str | None = None, **replace) -> bytes:
    (nx, ny), start, size, depth_dtype = TRAJECTORIES[k]
    states, odometry = authors_states(start, k)
    rgb, depth = frames(size, k, depth_dtype)
    features = {
        **authors_maps(nx, ny),
        "states": states,
        "odometry": odometry,
        "rgb": rgb,
        "depth": depth,
    }
    ex = decode_example(house3d_example(**features))
    ex.update(replace)
    if drop:
        del ex[drop]
    return encode_example(ex)


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("house3d")
    (root / "train").mkdir()
    write_tfrecord(root / "train" / "a.tfrecords", [record(0), record(1)])
    write_tfrecord(root / "train" / "b.tfrecords", [record(2)])
    return root


@pytest.fixture(scope="module")
def dataset(files) -> TFRecordTrajectoryDataset:
    return TFRecordTrajectoryDataset(
        files / "train", sensors=("rgb", "depth"), map_channels=("walls", "doors", "rooms"),
        room_ids=True,
    )  # fmt: skip


def _bitwise_crc32c(data: bytes) -> int:
    """CRC-32C one bit at a time (reflected polynomial 0x82F63B78), the definition."""
    reg = 0xFFFFFFFF
    for byte in data:
        reg ^= byte
        for _ in range(8):
            reg = (reg >> 1) ^ (0x82F63B78 if reg & 1 else 0)
    return reg ^ 0xFFFFFFFF


def test_crc32c_known_vectors():
    assert crc32c(b"123456789") == 0xE3069283
    assert crc32c(bytes(32)) == 0x8A9136AA
    assert crc32c(b"\xff" * 32) == 0x62A8AB43  # RFC 3720, B.4
    assert crc32c(bytes(range(32))) == 0x46DD794E
    assert crc32c(b"") == 0
    data = np.random.default_rng(0).integers(0, 256, 5003, dtype=np.uint8).tobytes()
    assert crc32c(data) == _bitwise_crc32c(data)
    assert crc32c(memoryview(data)[7:]) == _bitwise_crc32c(data[7:])
    crc = crc32c(b"123456789")
    assert masked_crc32c(b"123456789") == ((((crc >> 15) | (crc << 17)) + 0xA282EAD8) & 0xFFFFFFFF)


def _varint(v: int) -> bytes:
    v &= (1 << 64) - 1
    out = bytearray()
    while v >= 0x80:
        out.append(v & 0x7F | 0x80)
        v >>= 7
    return bytes(out) + bytes([v])


def _delimited(tag: int, payload: bytes) -> bytes:
    return bytes([tag]) + _varint(len(payload)) + payload


def test_example_round_trip_and_unpacked_numbers():
    features = {
        "images": [b"\x89PNG...", b"", b"\x00\x01"],
        "one": b"abc",
        "floats": np.array([1.5, -2.25, 3e9], np.float32),
        "ints": np.array([0, 1, -1, 2**62, -(2**63)], np.int64),
        "none": [],
    }
    back = decode_example(encode_example(features))
    assert set(back) == set(features)
    assert back["images"] == features["images"] and back["one"] == [b"abc"] and back["none"] == []
    np.testing.assert_array_equal(back["floats"], features["floats"])
    np.testing.assert_array_equal(back["ints"], features["ints"])
    assert back["floats"].dtype == np.float32 and back["ints"].dtype == np.int64
    assert encode_example(back) == encode_example(features)  # deterministic bytes
    # Hand-written wire bytes: unpacked floats (wire type 5) and int64s (wire type 0), and
    # an unknown field in the Example, which is skipped.
    floats = b"".join(b"\x0d" + struct.pack("<f", v) for v in (1.5, -2.0))
    ints = b"\x08" + _varint(5) + b"\x08" + _varint(-1)
    entries = _delimited(0x0A, _delimited(0x0A, b"f") + _delimited(0x12, _delimited(0x12, floats)))
    entries += _delimited(0x0A, _delimited(0x0A, b"i") + _delimited(0x12, _delimited(0x1A, ints)))
    example = _delimited(0x0A, entries) + b"\x28\x07"  # field 5, varint 7
    back = decode_example(example)
    np.testing.assert_array_equal(back["f"], [1.5, -2.0])
    np.testing.assert_array_equal(back["i"], [5, -1])
    # a name given twice: the last entry wins (a map's rule); an entry without a value
    twice = _delimited(0x0A, _delimited(0x0A, b"n") + _delimited(0x12, _delimited(0x0A, b"")))
    twice += _delimited(0x0A, _delimited(0x0A, b"n") + _delimited(0x12, _delimited(0x12, b"")))
    twice += _delimited(0x0A, _delimited(0x0A, b"bare"))
    back = decode_example(_delimited(0x0A, twice))
    assert back["bare"] == [] and back["n"].dtype == np.float32 and back["n"].size == 0
    bad_name = _delimited(0x0A, _delimited(0x0A, _delimited(0x0A, b"\xff")))
    with pytest.raises(DatasetError, match="not UTF-8"):
        decode_example(bad_name)


def test_example_bytes_are_the_hand_written_encoders():
    # The wire bytes pfnets wrote before it used protobuf (its own encoder, names sorted by
    # code point, packed numbers, an empty name's key kept). A name that is a prefix of
    # another ("a", "ab") is where protobuf's own map order differs from sorted order.
    features = {
        "ab": np.array([1.5, -0.0, np.inf], np.float32),
        "a": np.array([2**64 - 1, 3], np.uint64),
        "abc": [b"x", b""],
        "B": np.array([[0.1, 0.2]]),
        "": b"empty name",
        "\u00e9": np.array([True, False]),
        "none": [],
        "nf": np.zeros(0, np.float32),
        "ni": np.zeros(0, np.int64),
    }
    data = encode_example(features)
    assert hashlib.sha256(data).hexdigest()[:16] == "458b9efc137fc045"
    assert encode_example({}) == b"\x0a\x00"
    back = decode_example(data)
    assert list(back) == sorted(features)
    np.testing.assert_array_equal(back["a"], [-1, 3])  # uint64 2**64 - 1: int64 -1


def test_framing_round_trip(tmp_path):
    blobs = [b"", b"x" * 5000, bytes(range(256))]
    path = tmp_path / "r.tfrecord"
    assert write_tfrecord(path, blobs) == 3
    index = index_tfrecord(path)
    assert [n for _, n in index] == [0, 5000, 256]
    assert list(iter_tfrecord(path)) == blobs
    head = path.read_bytes()[:12]
    assert struct.unpack("<Q", head[:8])[0] == 0
    assert struct.unpack("<I", head[8:])[0] == masked_crc32c(head[:8])


def test_items_have_the_hdf5_keys_dtypes_and_units(dataset):
    assert len(dataset) == 3 and dataset.steps_per_trajectory == T and dataset.channels == 10
    item = dataset[0]
    assert list(item) == [
        "map", "map_size", "map_resolution", "map_origin", "room_ids", "poses", "odometry",
        "rgb", "depth", "house", "trajectory", "start",
    ]  # fmt: skip
    assert item["map"].dtype == torch.float32 and item["map"].shape == (10, 30, 40)
    assert set(item["map"].unique().tolist()) == {0.0, 1.0}
    assert item["map_size"].tolist() == [30, 40] and item["map_size"].dtype == torch.int64
    assert item["map_resolution"].item() == pytest.approx(RES)
    assert item["map_origin"].tolist() == pytest.approx([-RES / 2, -RES / 2])
    assert item["room_ids"].dtype == torch.int64 and item["room_ids"].shape == (30, 40)
    assert item["poses"].dtype == torch.float32 and item["poses"].shape == (T, 3)
    assert item["odometry"].dtype == torch.float32 and item["odometry"].shape == (T, 3)
    assert item["rgb"].dtype == torch.uint8 and item["rgb"].shape == (T, 3, 56, 56)
    assert item["depth"].dtype == torch.float32 and item["depth"].shape == (T, 1, 56, 56)
    for key in ("house", "trajectory", "start"):
        assert item[key].dtype == torch.int64
    # poses: pixels x 2 cm, headings wrapped; odometry: robot-frame metres
    states, odometry = authors_states(TRAJECTORIES[0][1], 0)
    poses = item["poses"].double().numpy()
    np.testing.assert_allclose(poses[:, :2], states[:, :2] * RES, atol=1e-6)
    np.testing.assert_allclose(np.cos(poses[:, 2]), np.cos(states[:, 2]), atol=1e-5)
    assert np.all((-math.pi <= poses[:, 2]) & (poses[:, 2] < math.pi))
    odo = item["odometry"].double().numpy()
    np.testing.assert_allclose(odo[:, :2], odometry[:, :2] * RES, atol=1e-6)
    moved = compose(poses[:-1], odo[:-1])  # pfnets' convention: poses[t] (+) u_t = poses[t + 1]
    np.testing.assert_allclose(moved[:, :2], poses[1:, :2], atol=1e-5)
    np.testing.assert_allclose(np.cos(moved[:, 2] - poses[1:, 2]), 1, atol=1e-6)
    # RGB channels in R, G, B order; depth 0.1 m per unit (8-bit and 16-bit images)
    assert item["rgb"][:, :, 5, 7].tolist() == [[10 * t, 50, 200] for t in range(T)]
    assert item["depth"][:, 0, 3, 3].tolist() == pytest.approx([0.1 * (30 + t) for t in range(T)])
    second = dataset[1]
    assert second["depth"][:, 0, 0, 0].tolist() == pytest.approx([0.1 * (31 + t) for t in range(T)])
    assert (second["house"].item(), second["trajectory"].item()) == (1, 1)
    # 112-pixel frames come back at 56; a map of 50 x 24 pixels
    third = dataset[2]
    assert third["rgb"].shape == (T, 3, 56, 56) and third["map"].shape == (10, 24, 50)
    assert third["rgb"][:, 0, 20, 20].tolist() == [10 * t + 2 for t in range(T)]
    assert (third["house"].item(), third["trajectory"].item()) == (2, 0)


def _pixel(item, xy) -> tuple[int, int]:
    """(row, column) of the map pixel holding world point ``xy`` (pfnets' convention)."""
    uv = (np.asarray(xy) - item["map_origin"].numpy()) / item["map_resolution"].item()
    return int(np.floor(uv[1])), int(np.floor(uv[0]))


def test_map_pixels_land_where_the_authors_put_them(dataset):
    item = dataset[0]
    walls, doors, rooms = item["map"][0], item["map"][1], item["map"][2:]
    # the authors' wall pixel image[x=10, y=20]: the pixel centred on (0.20 m, 0.40 m)
    assert _pixel(item, (0.20, 0.40)) == (20, 10) and walls[20, 10] == 1
    assert walls[10, 20] == 0  # the transposed position is free
    assert walls[3, 12] == 0 and walls[3, 13] == 1  # grey 100 free, grey 200 wall
    assert walls[0].all() and walls[-1].all() and walls[:, 0].all() and walls[:, -1].all()
    assert walls[1:-1, 1:-1].sum() == 2
    assert doors[5, 25] == 1 and doors.sum() == 1
    # room types: bit 0 at x < 22, bit 2 at x >= 18; bit 8 is not a channel
    assert rooms.shape == (8, 30, 40)
    assert rooms[0, :, :22].all() and not rooms[0, :, 22:].any()
    assert rooms[2, :, 18:].all() and not rooms[2, :, :18].any()
    assert not rooms[[1, 3, 4, 5, 6, 7]].any()


def test_room_id_of_the_start_pose(dataset):
    for i, room in ((0, ROOM_LEFT), (1, ROOM_HIGH)):
        item = dataset[i]
        v, u = _pixel(item, item["poses"][0, :2].numpy())
        assert item["room_ids"][v, u] == room
    item = dataset[0]
    assert item["room_ids"][0, 39] == ROOM_LOW and item["room_ids"][29, 39] == ROOM_HIGH
    # the authors' one-room belief: uniform over the start pose's room id
    rng = np.random.default_rng(0)
    start = dataset[1]["poses"][0].numpy()
    particles = dataset.initial_particles("one-room", 1, start, 200, rng)
    ids = dataset.room_ids(1)
    rows, cols = zip(*(_pixel(item, p[:2]) for p in particles), strict=True)
    assert (ids[list(rows), list(cols)] == ROOM_HIGH).all()
    assert particles.shape == (200, 3) and np.all(np.abs(particles[:, 2]) <= math.pi)
    tracking = dataset.initial_particles("tracking", 0, item["poses"][0].numpy(), 50, rng)
    assert tracking.shape == (50, 3)
    # That sampler is the support "rooms" (None names it); the files hold no free space.
    again = dataset.initial_particles("one-room", 1, start, 200, np.random.default_rng(0), "rooms")
    np.testing.assert_array_equal(again, particles)
    with pytest.raises(ConfigError, match="room-id mask only"):
        dataset.initial_particles("one-room", 1, start, 5, rng, "free")


def test_segments_and_steps(files, dataset):
    seg = TFRecordTrajectoryDataset(files / "train", segment_length=2, room_ids=False)
    assert len(seg) == 9
    assert [int(seg[i]["start"]) for i in range(3)] == [0, 2, 4]
    assert "room_ids" not in seg[0] and seg[0]["map"].shape == (1, 30, 40)
    for i in range(3):
        part = seg[i]
        whole = dataset[0]
        assert part["poses"].shape == (2, 3) and part["rgb"].shape == (2, 3, 56, 56)
        s = int(part["start"])
        # torch.equal, not torch.testing: its first call imports seconds of torch.distributed
        assert torch.equal(part["poses"], whole["poses"][s : s + 2])
        assert torch.equal(part["rgb"], whole["rgb"][s : s + 2])
    short = TFRecordTrajectoryDataset(files / "train", steps=4, segment_length=3)
    assert len(short) == 3 and short[0]["poses"].shape == (3, 3)
    assert short.houses_of_items() == [0, 1, 2]


def test_collate_two_items(dataset):
    batch = collate_trajectories([dataset[0], dataset[2]])
    assert batch["map"].shape == (2, 10, 30, 50) and batch["room_ids"].shape == (2, 30, 50)
    assert batch["map_size"].tolist() == [[30, 40], [24, 50]]
    assert batch["poses"].shape == (2, T, 3) and batch["rgb"].shape == (2, T, 3, 56, 56)
    assert batch["map"][1, :, 24:].abs().sum() == 0  # padded on top
    assert (batch["room_ids"][1, 24:] == -1).all()
    loader = torch.utils.data.DataLoader(dataset, batch_size=3, collate_fn=collate_trajectories)
    assert next(iter(loader))["depth"].shape == (3, T, 1, 56, 56)


def test_open_dataset_layouts(files, tmp_path):
    ds = open_dataset(files, "train", sensors=("depth",), generation="gen3")
    assert isinstance(ds, TFRecordTrajectoryDataset) and len(ds) == 3
    # the authors' layout: root/<split>.tfrecords
    write_tfrecord(tmp_path / "test.tfrecords", [record(1)])
    ds = open_dataset(tmp_path, "test", segment_length=3)
    assert len(ds) == 2 and ds.files == [tmp_path / "test.tfrecords"]
    with pytest.raises(DatasetError, match="no house files"):
        open_dataset(tmp_path, "valid")
    with pytest.raises(ValueError, match="not in the authors' files"):
        TFRecordTrajectoryDataset(files / "train", sensors=("lidar",))


def _bad(tmp_path: Path, records: list[bytes], name: str = "bad.tfrecords") -> Path:
    path = tmp_path / name
    write_tfrecord(path, records)
    return path


def test_truncated_file_and_bad_crcs(tmp_path):
    path = _bad(tmp_path, [record(0), record(1)])
    data = path.read_bytes()
    path.write_bytes(data[:-10])
    with pytest.raises(DatasetError, match=r"bad\.tfrecords: record 1: truncated file"):
        TFRecordTrajectoryDataset(path)
    path.write_bytes(data[:5])
    with pytest.raises(DatasetError, match=r"bad\.tfrecords: record 0: truncated file"):
        TFRecordTrajectoryDataset(path)
    # a flipped byte in record 1's data: found when record 1 is read
    first = index_tfrecord(_bad(tmp_path, [record(0), record(1)], "ok.tfrecords"))
    offset = first[1][0] + 100
    path.write_bytes(data[:offset] + bytes([data[offset] ^ 1]) + data[offset + 1 :])
    ds = TFRecordTrajectoryDataset(path)
    ds[0]
    with pytest.raises(DatasetError, match=r"bad\.tfrecords: record 1: bad data CRC") as e:
        ds[1]
    assert "\n" not in str(e.value)
    # a flipped byte in a length: found by the index
    path.write_bytes(data[:2] + bytes([data[2] ^ 1]) + data[3:])
    with pytest.raises(DatasetError, match=r"bad\.tfrecords: record 0: bad length CRC"):
        TFRecordTrajectoryDataset(path)
    path.write_bytes(b"")
    with pytest.raises(DatasetError, match=r"bad\.tfrecords: no records"):
        TFRecordTrajectoryDataset(path)


def test_missing_feature_and_bad_states(tmp_path):
    path = _bad(tmp_path, [record(0), record(1, drop="rgb")])
    ds = TFRecordTrajectoryDataset(path, sensors=("rgb",))
    with pytest.raises(DatasetError, match=r"bad\.tfrecords: record 1: feature 'rgb': missing"):
        ds[1]
    ds = TFRecordTrajectoryDataset(path, sensors=("depth",), map_channels=("walls", "doors"))
    ds[1]  # no rgb needed
    path = _bad(tmp_path, [record(0, drop="map_door")], "nodoor.tfrecords")
    with pytest.raises(DatasetError, match=r"nodoor\.tfrecords: record 0: feature 'map_door'"):
        TFRecordTrajectoryDataset(path, map_channels=("walls", "doors"))[0]
    path = _bad(tmp_path, [record(0), record(1, states=[b"\x00" * 70])], "states.tfrecords")
    with pytest.raises(
        DatasetError, match=r"states\.tfrecords: record 1: feature 'states': 70 bytes"
    ):
        TFRecordTrajectoryDataset(path)[1]
    short = np.zeros((4, 3), np.float32).tobytes()
    path = _bad(tmp_path, [record(0), record(1, states=[short])], "short.tfrecords")
    with pytest.raises(
        DatasetError, match=r"short\.tfrecords: record 1: feature 'states': 4 steps"
    ):
        TFRecordTrajectoryDataset(path)[1]
    junk = b"\x0a\x40" + bytes(10)  # field 1 says 64 bytes, 10 follow
    path = _bad(tmp_path, [record(0), junk], "junk.tfrecords")
    with pytest.raises(DatasetError, match=r"junk\.tfrecords: record 1: not a tf.train.Example"):
        TFRecordTrajectoryDataset(path)[1]
    path = _bad(tmp_path, [record(0, map_wall=[b"not an image"])], "img.tfrecords")
    with pytest.raises(DatasetError, match=r"img\.tfrecords: record 0: feature 'map_wall'"):
        TFRecordTrajectoryDataset(path)[0]


def test_the_reader_is_a_dataset(dataset):
    assert isinstance(dataset, Dataset)
    assert dataset.plan(0) is None
    with pytest.raises(ConfigError, match="tracking and one-room only"):
        dataset.initial_particles("two-rooms", 0, dataset[0]["poses"][0].numpy(), 5, None)


@pytest.mark.parametrize(
    ("module", "package"), [("google_crc32c", "google-crc32c"), ("google.protobuf", "protobuf")]
)
def test_without_the_extra_a_one_line_error_names_it(files, monkeypatch, module, package):
    # As if the package were not installed: importing it raises ImportError. The modules
    # that need it are imported afresh (monkeypatch puts the loaded ones back afterwards).
    monkeypatch.setitem(sys.modules, module, None)
    for name in ("records", "example", "house3d", "tfrecord"):
        monkeypatch.delitem(sys.modules, f"pfnets.data.{name}")
    with pytest.raises(ConfigError, match=rf"needs? .*{package}.*'pfnets\[tfrecord\]'") as e:
        open_dataset(files, "train")
    assert "\n" not in str(e.value)
