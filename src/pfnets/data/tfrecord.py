"""Read the PF-net authors' House3D TFRecord files without TensorFlow.

Three layers, each usable on its own:

- **Framing**: a TFRecord file is a sequence of records, each
  ``uint64 length (little-endian) | uint32 masked CRC-32C of those 8 bytes |
  data | uint32 masked CRC-32C of data``. :func:`crc32c`, :func:`masked_crc32c`,
  :func:`index_tfrecord`, :func:`read_record` and :func:`write_tfrecord`.
- **tf.train.Example**: a minimal protobuf wire-format codec for
  ``Example{features: Features{feature: map<string, Feature>}}``,
  ``Feature{bytes_list | float_list | int64_list}``: :func:`decode_example` and
  :func:`encode_example`. The ``protobuf`` package is not needed.
- **The authors' trajectory schema**: :class:`TFRecordTrajectoryDataset`, a
  PyTorch Dataset whose items have the keys, dtypes, shapes, units and
  conventions of :class:`~pfnets.data.dataset.TrajectoryDataset` (the HDF5
  reader), so training, evaluation and :func:`~pfnets.data.dataset.collate_trajectories`
  take either; :func:`house3d_example` writes a record in that schema (tests,
  converters); :func:`open_dataset` picks the reader for a dataset directory.

The conversion from the authors' conventions (``docs/tfrecord.md``):

- The authors' map images are indexed ``image[x, y]`` (image row = x). Our maps
  are (C, H, W) = (channel, y, x) with row 0 at the bottom, so every map image
  is transposed once: ``map[c, y, x] = image[x, y]``.
- The authors place pixel i's value at coordinate i (their spatial transformer
  interpolates between integer coordinates and their room sampler rounds with
  ``rint``), so pixel i covers [i - 1/2, i + 1/2). Poses are therefore the
  authors' pixel coordinates times the resolution (2 cm), and the map origin
  (the lower-left corner of pixel (0, 0)) is (-res/2, -res/2).
- Wall and door images hold 255 on walls (doors) and 0 elsewhere. The authors'
  reader inverts them (``255 - img``) only so that zero padding reads as an
  obstacle, and their network undoes it (``1 - 2 x / 255``). Our channels are 1
  on walls (doors): pixels of at least half the full scale.
- ``map_roomtype`` is a 16-bit image, bit i = room category i. Our ``rooms``
  channels are bits 0..7, in the file's order (the authors' categories, not
  :data:`~pfnets.world.plan.ROOM_CATEGORIES`).
- ``states`` and ``odometry`` are float32 (T, 3): x, y in pixels, theta in
  radians; odometry is the robot-frame motion t -> t+1 (the authors' transition
  model rotates it by the particle's heading). x, y are scaled to metres and
  angles wrapped to [-pi, pi).
- ``rgb`` frames come back as uint8 RGB (the authors' OpenCV reader fed BGR),
  depth frames as float32 ``value * depth_scale`` metres, both resized to
  ``image_size`` when the file's frames are another size.
"""

from __future__ import annotations

import io
import math
import os
import struct
from collections import OrderedDict
from collections.abc import Iterable, Iterator, Mapping, Sequence
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from PIL import Image
from torch.utils.data import Dataset

from pfnets.atomic import atomic_path
from pfnets.data.config import SPLITS
from pfnets.errors import ConfigError, DatasetError
from pfnets.geometry import wrap_angle
from pfnets.world.maps import MAP_CHANNELS, map_channel_count

if TYPE_CHECKING:
    from pfnets.data.dataset import TrajectoryDataset

__all__ = [
    "crc32c",
    "masked_crc32c",
    "index_tfrecord",
    "read_record",
    "iter_tfrecord",
    "frame_record",
    "write_tfrecord",
    "WireError",
    "decode_example",
    "encode_example",
    "house3d_example",
    "TFRecordTrajectoryDataset",
    "tfrecord_files",
    "open_dataset",
    "HOUSE3D_RESOLUTION",
    "TFRECORD_SENSORS",
]

#: The authors' maps: metres per pixel.
HOUSE3D_RESOLUTION = 0.02
#: The sensors the authors' files hold.
TFRECORD_SENSORS: tuple[str, ...] = ("rgb", "depth")
#: File name endings of TFRecord files that :func:`tfrecord_files` finds.
_SUFFIXES = (".tfrecord", ".tfrecords")

# ----------------------------------------------------------------------------- CRC-32C

_POLY = 0x82F63B78  # Castagnoli polynomial 0x1EDC6F41, bit-reversed (the CRC is reflected)
_MASK_DELTA = 0xA282EAD8
_U32 = 0xFFFFFFFF
# Below this many bytes the plain table loop beats the vectorized lanes.
_SCALAR_BYTES = 2048


def _crc_table() -> np.ndarray:
    """table[b]: the register after shifting byte b through 8 reflected CRC steps (256,)."""
    t = np.arange(256, dtype=np.uint32)
    for _ in range(8):
        t = np.where(t & 1, (t >> 1) ^ np.uint32(_POLY), t >> 1).astype(np.uint32)
    return t


_TABLE = _crc_table()
_TABLE_LIST: list[int] = _TABLE.tolist()


def _scalar_update(reg: int, data: bytes | memoryview | np.ndarray) -> int:
    """Feed ``data`` through the raw CRC register (no initial value, no final xor)."""
    table = _TABLE_LIST
    for b in bytes(data):
        reg = table[(reg ^ b) & 0xFF] ^ (reg >> 8)
    return reg


def _byte_tables(columns: np.ndarray) -> np.ndarray:
    """The (4, 256) byte tables of the GF(2)-linear map on 32-bit registers whose image of
    bit j is ``columns[j]``: ``op(x) = T[0][x & 255] ^ T[1][x >> 8 & 255] ^ ...``."""
    bits = ((np.arange(256)[:, None] >> np.arange(8)) & 1).astype(bool)  # (256, 8)
    return np.stack(
        [
            np.bitwise_xor.reduce(np.where(bits, columns[8 * k : 8 * k + 8], 0), axis=1)
            for k in range(4)
        ]
    ).astype(np.uint32)


def _apply(tables: np.ndarray, x: np.ndarray) -> np.ndarray:
    return (
        tables[0][x & 0xFF]
        ^ tables[1][(x >> 8) & 0xFF]
        ^ tables[2][(x >> 16) & 0xFF]
        ^ tables[3][(x >> 24) & 0xFF]
    )


@lru_cache(maxsize=32)
def _zeros_operator(log2_n: int) -> tuple[list[int], ...]:
    """Byte tables of "feed 2**log2_n zero bytes" on the raw register, as lists.

    Feeding zeros is linear in the register, so it is a 32 x 32 matrix over GF(2);
    the one for 2n bytes is the one for n applied twice (log2_n squarings).
    """
    unit = np.uint32(1) << np.arange(32, dtype=np.uint32)
    columns = _TABLE[unit & 0xFF] ^ (unit >> 8)  # one zero byte
    tables = _byte_tables(columns)
    for _ in range(log2_n):
        columns = _apply(tables, columns)
        tables = _byte_tables(columns)
    return tuple(t.tolist() for t in tables)


def _update(reg: int, data: bytes | memoryview) -> int:
    """The raw register after ``data``, computed on many lanes at once for long data.

    The data is cut into L lanes of n bytes; numpy runs the n table steps on all
    lanes together (each lane starting from 0), and the lanes are chained with the
    "n zero bytes" operator: crc(A + B) = zeros_n(crc(A)) ^ crc_from_0(B), because
    the CRC register update is linear. The rest (< n bytes) runs byte by byte.
    """
    size = len(data)
    if size < _SCALAR_BYTES:
        return _scalar_update(reg, data)
    log2_n = max(6, (math.isqrt(size) // 2).bit_length())  # n ~ sqrt(size): balances the loops
    n = 1 << log2_n
    lanes = size // n
    arr = np.frombuffer(data, dtype=np.uint8, count=lanes * n)
    steps = np.ascontiguousarray(arr.reshape(lanes, n).T)  # row j: byte j of every lane
    regs = np.zeros(lanes, dtype=np.uint32)
    table = _TABLE
    for row in steps:
        regs = table[(regs ^ row) & 0xFF] ^ (regs >> 8)
    t0, t1, t2, t3 = _zeros_operator(log2_n)
    for lane in regs.tolist():
        reg = t0[reg & 0xFF] ^ t1[(reg >> 8) & 0xFF] ^ t2[(reg >> 16) & 0xFF] ^ t3[reg >> 24] ^ lane
    return _scalar_update(reg, memoryview(data)[lanes * n :])


def crc32c(data: bytes | bytearray | memoryview) -> int:
    """CRC-32C (Castagnoli) of ``data``: reflected, initial value and final xor 0xFFFFFFFF.

    ``crc32c(b"123456789") == 0xE3069283``.
    """
    return _update(_U32, memoryview(data).cast("B")) ^ _U32


def masked_crc32c(data: bytes | bytearray | memoryview) -> int:
    """The TFRecord checksum of ``data``: CRC-32C rotated right by 15 bits plus 0xA282EAD8."""
    crc = crc32c(data)
    return ((((crc >> 15) | (crc << 17)) & _U32) + _MASK_DELTA) & _U32


# ----------------------------------------------------------------------------- framing

_HEADER = struct.Struct("<QI")  # length, masked CRC of the 8 length bytes
_FOOTER = struct.Struct("<I")  # masked CRC of the data


def index_tfrecord(path: str | Path) -> list[tuple[int, int]]:
    """(offset of the data, length in bytes) of every record of the file at ``path``.

    Reads only the 12-byte headers (seeking over the data) and checks each length's
    CRC and that the file holds the whole record.

    Raises:
        DatasetError: naming the file and the record (truncated, bad length CRC).
    """
    path = Path(path)
    try:
        size = path.stat().st_size
        out: list[tuple[int, int]] = []
        with open(path, "rb") as f:
            offset = 0
            while offset < size:
                i = len(out)
                f.seek(offset)
                head = f.read(_HEADER.size)
                if len(head) < _HEADER.size:
                    raise DatasetError(
                        f"{path}: record {i}: truncated file ({size - offset} bytes of a "
                        f"{_HEADER.size}-byte record header)"
                    )
                length, crc = _HEADER.unpack(head)
                if masked_crc32c(head[:8]) != crc:
                    raise DatasetError(
                        f"{path}: record {i}: bad length CRC (corrupt file, or not a TFRecord file)"
                    )
                end = offset + _HEADER.size + length + _FOOTER.size
                if end > size:
                    raise DatasetError(
                        f"{path}: record {i}: truncated file (the record needs {length} bytes of "
                        f"data, the file ends {end - size} bytes short)"
                    )
                out.append((offset + _HEADER.size, length))
                offset = end
    except OSError as e:
        raise DatasetError(f"{path}: unreadable ({e.strerror or e})") from None
    return out


def read_record(
    path: str | Path, offset: int, length: int, index: int = 0, verify: bool = True
) -> bytes:
    """The data of one record (located by :func:`index_tfrecord`), its CRC checked.

    ``index`` is only for the error message. Raises DatasetError naming the file and
    the record when the file is short or the data's CRC does not match.
    """
    try:
        with open(path, "rb") as f:
            f.seek(offset)
            blob = f.read(length + _FOOTER.size)
    except OSError as e:
        raise DatasetError(f"{path}: record {index}: unreadable ({e.strerror or e})") from None
    if len(blob) < length + _FOOTER.size:
        raise DatasetError(f"{path}: record {index}: truncated file")
    data = blob[:length]
    if verify and masked_crc32c(data) != _FOOTER.unpack_from(blob, length)[0]:
        raise DatasetError(f"{path}: record {index}: bad data CRC (corrupt file)")
    return data


def iter_tfrecord(path: str | Path, verify: bool = True) -> Iterator[bytes]:
    """The data of every record of the file at ``path``, in order."""
    for i, (offset, length) in enumerate(index_tfrecord(path)):
        yield read_record(path, offset, length, i, verify)


def frame_record(data: bytes) -> bytes:
    """One record in TFRecord framing: header, ``data``, footer."""
    head = struct.pack("<Q", len(data))
    return (
        head
        + struct.pack("<I", masked_crc32c(head))
        + bytes(data)
        + struct.pack("<I", masked_crc32c(data))
    )


def write_tfrecord(path: str | Path, records: Iterable[bytes | Mapping[str, Any]]) -> int:
    """Write ``records`` (serialized Examples, or feature mappings for :func:`encode_example`)
    to a TFRecord file at ``path``, atomically; returns how many were written."""
    n = 0
    with atomic_path(Path(path)) as tmp, open(tmp, "wb") as f:
        for rec in records:
            f.write(
                frame_record(rec if isinstance(rec, bytes | bytearray) else encode_example(rec))
            )
            n += 1
    return n


# ----------------------------------------------------------------------------- protobuf

#: A decoded feature: a bytes_list as a list of bytes, a float_list as float32 (n,), an
#: int64_list as int64 (n,).
FeatureValue = list[bytes] | np.ndarray


class WireError(ValueError):
    """Bytes that are not a well-formed protobuf message (what is wrong, where)."""


def _varint(buf: memoryview, pos: int) -> tuple[int, int]:
    result = shift = 0
    while True:
        if pos >= len(buf):
            raise WireError(f"truncated varint at byte {pos}")
        b = buf[pos]
        pos += 1
        result |= (b & 0x7F) << shift
        if b < 0x80:
            return result, pos
        shift += 7
        if shift >= 70:
            raise WireError(f"varint longer than 10 bytes at byte {pos}")


def _fields(buf: memoryview) -> Iterator[tuple[int, int, Any]]:
    """(field number, wire type, value) of each field of a message: an int for varints,
    a memoryview of the bytes for length-delimited, 64-bit and 32-bit fields."""
    pos, end = 0, len(buf)
    while pos < end:
        key, pos = _varint(buf, pos)
        number, wire = key >> 3, key & 7
        if number == 0:
            raise WireError(f"field number 0 at byte {pos}")
        if wire == 0:
            value, pos = _varint(buf, pos)
            yield number, wire, value
            continue
        if wire == 2:
            n, pos = _varint(buf, pos)
        elif wire in (1, 5):
            n = 8 if wire == 1 else 4
        else:  # 3, 4: the deprecated groups, which tf.train.Example never uses
            raise WireError(f"field {number}: unsupported wire type {wire}")
        if pos + n > end:
            raise WireError(f"field {number}: {n} bytes past the end of the message")
        yield number, wire, buf[pos : pos + n]
        pos += n


def _signed64(v: int) -> int:
    return v - (1 << 64) if v >= 1 << 63 else v


def _float_list(buf: memoryview) -> np.ndarray:
    parts = []
    for number, wire, value in _fields(buf):
        if number == 1 and wire in (2, 5):  # packed (2) or one float (5)
            if len(value) % 4:
                raise WireError(f"packed float_list of {len(value)} bytes")
            parts.append(np.frombuffer(value, "<f4"))
    return np.concatenate(parts).astype(np.float32) if parts else np.zeros(0, np.float32)


def _int64_list(buf: memoryview) -> np.ndarray:
    ints: list[int] = []
    for number, wire, value in _fields(buf):
        if number == 1 and wire == 2:  # packed: varints back to back
            pos = 0
            while pos < len(value):
                x, pos = _varint(value, pos)
                ints.append(_signed64(x))
        elif number == 1 and wire == 0:
            ints.append(_signed64(value))
    return np.array(ints, dtype=np.int64)


def _decode_feature(buf: memoryview) -> FeatureValue:
    """One Feature: its bytes_list (1), float_list (2) or int64_list (3); the last one set
    wins, as protobuf's oneof does. Packed and unpacked repeated numbers both decode."""
    out: FeatureValue = []
    for number, wire, value in _fields(buf):
        if wire != 2:
            continue  # not a Feature field: skipped, as protobuf skips unknown fields
        if number == 1:
            out = [bytes(v) for n, w, v in _fields(value) if n == 1 and w == 2]
        elif number == 2:
            out = _float_list(value)
        elif number == 3:
            out = _int64_list(value)
    return out


def decode_example(data: bytes | memoryview) -> dict[str, FeatureValue]:
    """The features of a serialized ``tf.train.Example``, by name.

    Raises:
        WireError: the bytes are not a well-formed Example.
    """
    features: dict[str, FeatureValue] = {}
    for number, wire, value in _fields(memoryview(data).cast("B")):
        if number != 1 or wire != 2:
            continue
        for n, w, entry in _fields(value):
            if n != 1 or w != 2:
                continue
            key, feature = "", memoryview(b"")
            for en, ew, ev in _fields(entry):
                if en == 1 and ew == 2:
                    try:
                        key = bytes(ev).decode("utf-8")
                    except UnicodeDecodeError:
                        raise WireError("a feature name that is not UTF-8") from None
                elif en == 2 and ew == 2:
                    feature = ev
            features[key] = _decode_feature(feature)
    return features


def _put_varint(out: bytearray, v: int) -> None:
    v &= (1 << 64) - 1  # negative int64: ten bytes of two's complement, as protobuf writes them
    while v >= 0x80:
        out.append((v & 0x7F) | 0x80)
        v >>= 7
    out.append(v)


def _put_bytes(out: bytearray, number: int, payload: bytes | bytearray) -> None:
    _put_varint(out, (number << 3) | 2)
    _put_varint(out, len(payload))
    out += payload


def _encode_feature(name: str, value: Any) -> bytes:
    body = bytearray()
    if isinstance(value, bytes | bytearray):
        value = [value]
    if isinstance(value, np.ndarray) and value.dtype.kind == "f":
        packed = np.ascontiguousarray(value, dtype="<f4").reshape(-1).tobytes()
        lst = bytearray()
        if packed:
            _put_bytes(lst, 1, packed)
        _put_bytes(body, 2, lst)
    elif isinstance(value, np.ndarray) and value.dtype.kind in "iub":
        packed_ints = bytearray()
        for v in value.reshape(-1).tolist():
            _put_varint(packed_ints, int(v))
        lst = bytearray()
        if packed_ints:
            _put_bytes(lst, 1, packed_ints)
        _put_bytes(body, 3, lst)
    elif isinstance(value, Sequence) and all(isinstance(v, bytes | bytearray) for v in value):
        lst = bytearray()
        for v in value:
            _put_bytes(lst, 1, v)
        _put_bytes(body, 1, lst)
    else:
        raise TypeError(
            f"feature {name!r}: expected bytes, a sequence of bytes or a numeric numpy array, "
            f"got {type(value).__name__}"
        )
    return bytes(body)


def encode_example(features: Mapping[str, Any]) -> bytes:
    """A serialized ``tf.train.Example`` of ``features`` (name -> bytes or a sequence of bytes:
    a bytes_list; a float numpy array: a packed float_list; an integer one: a packed
    int64_list). Names are written sorted, so equal features give equal bytes."""
    feats = bytearray()
    for name in sorted(features):
        entry = bytearray()
        _put_bytes(entry, 1, name.encode("utf-8"))
        _put_bytes(entry, 2, _encode_feature(name, features[name]))
        _put_bytes(feats, 1, entry)
    out = bytearray()
    _put_bytes(out, 1, feats)
    return bytes(out)


# ----------------------------------------------------------------------------- images


def _png(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(array).save(buf, format="PNG")
    return buf.getvalue()


def house3d_example(
    map_wall: np.ndarray,
    states: np.ndarray,
    odometry: np.ndarray,
    rgb: Sequence[np.ndarray] | np.ndarray = (),
    depth: Sequence[np.ndarray] | np.ndarray = (),
    map_door: np.ndarray | None = None,
    map_roomtype: np.ndarray | None = None,
    map_roomid: np.ndarray | None = None,
) -> bytes:
    """A serialized Example in the authors' schema, from arrays in the authors' conventions.

    Nothing is converted: the images are PNG-encoded as given and the states are
    written as raw float32.

    Args:
        map_wall: uint8 (X, Y), indexed [x, y] in pixels; 255 on walls, 0 elsewhere.
        states: (T, 3) x, y in map pixels, theta in radians.
        odometry: (T, 3) robot-frame motion t -> t+1, x, y in pixels, theta in radians.
        rgb: T uint8 (S, S, 3) frames, row 0 at the top.
        depth: T uint8 or uint16 (S, S) frames.
        map_door: uint8 (X, Y) like ``map_wall``, 255 on doors.
        map_roomtype: uint16 (X, Y), bit i set where room category i is.
        map_roomid: uint8 or uint16 (X, Y), the room id of each pixel.
    """
    features: dict[str, Any] = {
        "map_wall": _png(np.asarray(map_wall, np.uint8)),
        "states": np.asarray(states, "<f4").tobytes(),
        "odometry": np.asarray(odometry, "<f4").tobytes(),
        "rgb": [_png(np.asarray(f, np.uint8)) for f in rgb],
        "depth": [_png(np.asarray(f)) for f in depth],
    }
    if map_door is not None:
        features["map_door"] = _png(np.asarray(map_door, np.uint8))
    if map_roomtype is not None:
        features["map_roomtype"] = _png(np.asarray(map_roomtype, np.uint16))
    if map_roomid is not None:
        features["map_roomid"] = _png(np.asarray(map_roomid))
    return encode_example(features)


def _image(data: bytes, where: str) -> Image.Image:
    try:
        img = Image.open(io.BytesIO(data))
        img.load()
    except (OSError, ValueError, Image.DecompressionBombError) as e:
        raise DatasetError(f"{where}: not a decodable image ({e})") from None
    return img


def _gray(data: bytes, where: str) -> np.ndarray:
    """A single-channel image as an integer array (X, Y), its bit depth kept."""
    img = _image(data, where)
    if img.mode == "1":
        return np.asarray(img, np.uint8) * np.uint8(255)
    if img.mode in ("L", "P", "I", "I;16", "I;16L", "I;16B"):
        return np.asarray(img)
    raise DatasetError(f"{where}: expected a single-channel image, got mode {img.mode}")


def _full_scale(a: np.ndarray) -> int:
    """255 for 8-bit images, 65535 for deeper ones (Pillow reads 16-bit PNGs as I or I;16)."""
    return 255 if a.dtype == np.uint8 else 65535


# ----------------------------------------------------------------------------- the dataset


def tfrecord_files(path: str | Path) -> list[Path]:
    """The TFRecord files ``path`` names: the file itself, or a folder's ``*.tfrecord`` and
    ``*.tfrecords`` files, sorted. Raises DatasetError when there are none."""
    path = Path(path)
    if path.is_file():
        return [path]
    files = sorted(p for p in path.glob("*") if p.suffix in _SUFFIXES and p.is_file())
    if not files:
        raise DatasetError(f"{path}: no TFRecord files (*.tfrecord, *.tfrecords)")
    return files


class TFRecordTrajectoryDataset(Dataset):
    """Trajectories (or segments of them) of the authors' TFRecord files, as pfnets items.

    Construction reads only the record headers (one pass over each file); each item
    reads, checks and decodes its own record. Each record carries its own map, so a
    record is its own "house": ``house`` is the record's number over all the files,
    ``trajectory`` its index in its file (``records[house]`` = (file number, offset,
    length, index in file)).

    Args:
        paths: TFRecord files, or folders of them (see :func:`tfrecord_files`).
        sensors: which of :data:`TFRECORD_SENSORS` to return.
        map_channels: which of :data:`~pfnets.world.maps.MAP_CHANNELS` to stack into ``map``
            (``doors`` needs ``map_door``, ``rooms`` ``map_roomtype`` in the records).
        segment_length: cut each trajectory into consecutive segments of this many steps
            (a remainder shorter than it is dropped); None for whole trajectories.
        room_ids: also return the map's room-id image (needs ``map_roomid``).
        steps: use the first ``steps`` steps of every record (the authors' ``trajlen``);
            None: as many as the first record has. A record with fewer raises.
        resolution: metres per map pixel (the authors' maps: 2 cm).
        depth_scale: metres per unit of the depth images. The default, 0.1, maps the
            authors' depth scaling (``2 v / 100 - 1``) onto pfnets' (``2 d / depth_max - 1``
            with the default ``depth_max`` = 10 m).
        image_size: frames of another size are resized (bilinear) to this many pixels.
        verify: check every record's data CRC when it is read.
        map_cache: decoded maps kept per process.

    Items are dicts of tensors, as :class:`~pfnets.data.dataset.TrajectoryDataset` gives:
        ``map`` (C, H, W) float32 in {0, 1}, row 0 at the bottom; ``map_size`` (2,) int64 =
        (H, W); ``map_resolution`` () m/pixel; ``map_origin`` (2,) m = (-res/2, -res/2);
        ``poses`` (T, 3) and ``odometry`` (T, 3) float32 (m, m, rad); ``rgb`` (T, 3, S, S)
        uint8; ``depth`` (T, 1, S, S) float32 metres; ``house``, ``trajectory``, ``start``
        () int64; ``room_ids`` (H, W) int64 (the file's ids) when asked for.
    """

    def __init__(
        self,
        paths: str | Path | Sequence[str | Path],
        sensors: tuple[str, ...] = ("rgb",),
        map_channels: tuple[str, ...] = ("walls",),
        segment_length: int | None = None,
        room_ids: bool = False,
        steps: int | None = None,
        resolution: float = HOUSE3D_RESOLUTION,
        depth_scale: float = 0.1,
        image_size: int = 56,
        verify: bool = True,
        map_cache: int = 8,
    ) -> None:
        bad = [s for s in sensors if s not in TFRECORD_SENSORS]
        if bad:
            raise ValueError(
                f"sensors: {bad} are not in the authors' files; expected some of "
                f"{list(TFRECORD_SENSORS)}"
            )
        bad = [c for c in map_channels if c not in MAP_CHANNELS]
        if bad or not map_channels:
            raise ValueError(
                f"map_channels: expected a non-empty subset of {list(MAP_CHANNELS)}, got "
                f"{list(map_channels)}"
            )
        for name, value in (("segment_length", segment_length), ("steps", steps)):
            if value is not None and value < 1:
                raise ValueError(f"{name}: expected a positive integer, got {value}")
        if resolution <= 0 or depth_scale <= 0 or image_size < 1:
            raise ValueError("resolution, depth_scale and image_size must be positive")
        if isinstance(paths, str | Path):
            paths = [paths]
        self.files: list[Path] = [f for p in paths for f in tfrecord_files(p)]
        self.sensors = tuple(sensors)
        self.map_channels = tuple(map_channels)
        self.segment_length = segment_length
        self.with_room_ids = room_ids
        self.resolution = float(resolution)
        self.depth_scale = float(depth_scale)
        self.image_size = int(image_size)
        self.verify = verify
        #: (file number, data offset, data length, index in the file) of every record.
        self.records: list[tuple[int, int, int, int]] = []
        for h, path in enumerate(self.files):
            found = index_tfrecord(path)
            if not found:
                raise DatasetError(f"{path}: no records (empty file)")
            self.records += [(h, off, n, i) for i, (off, n) in enumerate(found)]
        if steps is None:
            steps = len(self._states(self._example(0), 0, "states"))
            if steps < 1:
                raise DatasetError(f"{self.files[0]}: record 0: feature 'states' is empty")
        self.steps_per_trajectory = steps
        seg = steps if segment_length is None else segment_length
        self._index = [
            (r, start) for r in range(len(self.records)) for start in range(0, steps - seg + 1, seg)
        ]
        self._pid = os.getpid()
        self._maps: OrderedDict[int, dict[str, torch.Tensor]] = OrderedDict()
        self._map_cache = map_cache

    def __len__(self) -> int:
        return len(self._index)

    @property
    def channels(self) -> int:
        """Number of map channels C (``rooms`` counts 8)."""
        return map_channel_count(self.map_channels)

    def _where(self, r: int, feature: str | None = None) -> str:
        h, _, _, i = self.records[r]
        return f"{self.files[h]}: record {i}" + (f": feature {feature!r}" if feature else "")

    def _example(self, r: int) -> dict[str, FeatureValue]:
        h, offset, length, i = self.records[r]
        data = read_record(self.files[h], offset, length, i, self.verify)
        try:
            return decode_example(data)
        except WireError as e:
            raise DatasetError(f"{self._where(r)}: not a tf.train.Example ({e})") from None

    def _feature(self, ex: dict[str, FeatureValue], r: int, name: str) -> FeatureValue:
        if name not in ex:
            have = ", ".join(sorted(ex)) or "none"
            raise DatasetError(f"{self._where(r, name)}: missing (the record has: {have})")
        return ex[name]

    def _bytes(self, ex: dict[str, FeatureValue], r: int, name: str) -> list[bytes]:
        value = self._feature(ex, r, name)
        if not isinstance(value, list) or not value:
            kind = "an empty bytes_list" if isinstance(value, list) else "not a bytes_list"
            raise DatasetError(f"{self._where(r, name)}: {kind}")
        return value

    def _states(self, ex: dict[str, FeatureValue], r: int, name: str) -> np.ndarray:
        """A (T, 3) float64 feature: one entry of raw float32 bytes (the authors'), or a
        float_list."""
        value = self._feature(ex, r, name)
        if isinstance(value, np.ndarray) and value.dtype.kind == "f" and value.size % 3 == 0:
            return value.astype(np.float64).reshape(-1, 3)
        if not isinstance(value, list) or len(value) != 1:
            raise DatasetError(
                f"{self._where(r, name)}: expected one entry of float32 (T, 3) bytes"
            )
        if len(value[0]) % 12:
            raise DatasetError(
                f"{self._where(r, name)}: {len(value[0])} bytes, not float32 (T, 3) (a multiple "
                "of 12)"
            )
        return np.frombuffer(value[0], "<f4").astype(np.float64).reshape(-1, 3)

    def _map_image(self, ex: dict[str, FeatureValue], r: int, name: str) -> np.ndarray:
        """The feature's map image in pfnets' layout (H, W) = (y, x): the authors' [x, y]
        transposed."""
        return np.ascontiguousarray(_gray(self._bytes(ex, r, name)[0], self._where(r, name)).T)

    def _house_map(self, r: int, ex: dict[str, FeatureValue]) -> dict[str, torch.Tensor]:
        if os.getpid() != self._pid:  # forked into a DataLoader worker: start a fresh cache
            self._maps, self._pid = OrderedDict(), os.getpid()
        if r in self._maps:
            self._maps.move_to_end(r)
            return self._maps[r]
        walls = self._map_image(ex, r, "map_wall")
        shape = walls.shape
        layers = []
        for name in self.map_channels:
            feature = {"walls": "map_wall", "doors": "map_door", "rooms": "map_roomtype"}[name]
            img = walls if name == "walls" else self._map_image(ex, r, feature)
            if img.shape != shape:
                raise DatasetError(
                    f"{self._where(r, feature)}: map of {img.shape[1]} x {img.shape[0]} pixels, "
                    f"map_wall has {shape[1]} x {shape[0]}"
                )
            if name == "rooms":
                bits = np.arange(MAP_CHANNELS["rooms"], dtype=np.int64)
                layers.append((img.astype(np.int64)[None] >> bits[:, None, None]) & 1)
            else:  # 255 on walls (doors); anti-aliased grey splits at half the full scale
                layers.append((img >= (_full_scale(img) + 1) // 2)[None])
        stacked = np.concatenate(layers).astype(np.float32)
        res = self.resolution
        entry = {
            "map": torch.from_numpy(stacked),
            "map_size": torch.tensor(shape, dtype=torch.int64),
            "map_resolution": torch.tensor(res),
            "map_origin": torch.tensor([-res / 2, -res / 2], dtype=torch.float32),
        }
        if self.with_room_ids:
            entry["room_ids"] = torch.from_numpy(self._room_ids(r, ex, shape))
        self._maps[r] = entry
        if len(self._maps) > self._map_cache:
            self._maps.popitem(last=False)
        return entry

    def _room_ids(self, r: int, ex: dict[str, FeatureValue], shape: tuple[int, ...]) -> np.ndarray:
        ids = self._map_image(ex, r, "map_roomid")
        if ids.shape != shape:
            raise DatasetError(
                f"{self._where(r, 'map_roomid')}: map of {ids.shape[1]} x {ids.shape[0]} pixels, "
                f"map_wall has {shape[1]} x {shape[0]}"
            )
        return ids.astype(np.int64)

    def _frames(
        self, ex: dict[str, FeatureValue], r: int, name: str, start: int, stop: int
    ) -> torch.Tensor:
        """Frames ``start:stop`` of ``rgb`` (T, 3, S, S) uint8 or ``depth`` (T, 1, S, S) m."""
        frames = self._bytes(ex, r, name)
        if len(frames) < stop:
            raise DatasetError(
                f"{self._where(r, name)}: {len(frames)} frames, the dataset reads "
                f"{self.steps_per_trajectory} steps"
            )
        s = self.image_size
        out = []
        for t in range(start, stop):
            where = f"{self._where(r, name)}: frame {t}"
            if name == "rgb":
                img = _image(frames[t], where).convert("RGB")
                if img.size != (s, s):
                    img = img.resize((s, s), Image.Resampling.BILINEAR)
                out.append(np.asarray(img, np.uint8).transpose(2, 0, 1))
            else:
                d = _gray(frames[t], where).astype(np.float32)
                if d.shape != (s, s):
                    d = np.asarray(Image.fromarray(d).resize((s, s), Image.Resampling.BILINEAR))
                out.append((d * np.float32(self.depth_scale))[None])
        return torch.from_numpy(np.stack(out))

    def houses_of_items(self) -> list[int]:
        """The house (here: record number) of every item, in item order."""
        return [r for r, _ in self._index]

    def plan(self, h: int) -> None:
        """The authors' files hold no floor plan: None (room beliefs come from
        :meth:`initial_particles` and the room-id image instead)."""
        return None

    def room_ids(self, h: int) -> np.ndarray:
        """The room-id image (H, W) int64 of record ``h`` in pfnets' layout (row = y)."""
        ex = self._example(h)
        shape = self._map_image(ex, h, "map_wall").shape
        return self._room_ids(h, ex, shape)

    def initial_particles(
        self, task: str, house: int, pose: np.ndarray, k: int, rng: np.random.Generator
    ) -> np.ndarray:
        """K initial particles (K, 3) for a robot at ``pose`` (3,) (m, m, rad) in record
        ``house``, for ``tracking`` (as :func:`~pfnets.data.beliefs.initial_particles`) or
        ``one-room``: uniform over the pixels whose room id is the id at the pose (the
        authors' sampler), headings uniform in [-pi, pi)."""
        from pfnets.data.beliefs import initial_particles

        if task == "tracking":
            return initial_particles(task, pose, k, rng)
        if task != "one-room":
            raise ConfigError(f"task {task}: the authors' files support tracking and one-room only")
        ids = self.room_ids(house)
        res = self.resolution
        u, v = np.floor((np.asarray(pose[:2], np.float64) + res / 2) / res).astype(np.int64)
        if not (0 <= v < ids.shape[0] and 0 <= u < ids.shape[1]):
            raise DatasetError(f"{self._where(house, 'map_roomid')}: the pose lies off the map")
        rows, cols = np.nonzero(ids == ids[v, u])
        pick = rng.integers(0, rows.size, k)
        xy = (np.stack([cols[pick], rows[pick]], 1) + rng.uniform(0, 1, (k, 2))) * res - res / 2
        theta = wrap_angle(rng.uniform(-math.pi, math.pi, (k, 1)))
        return np.concatenate([xy, theta], 1)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        if not 0 <= i < len(self._index):
            raise IndexError(f"index {i} out of range for {len(self._index)} items")
        r, start = self._index[i]
        stop = start + (self.segment_length or self.steps_per_trajectory)
        ex = self._example(r)
        item: dict[str, torch.Tensor] = dict(self._house_map(r, ex))
        res = self.resolution
        states = self._states(ex, r, "states")
        if len(states) < self.steps_per_trajectory:
            raise DatasetError(
                f"{self._where(r, 'states')}: {len(states)} steps, the dataset reads "
                f"{self.steps_per_trajectory} (steps={self.steps_per_trajectory})"
            )
        odometry = self._states(ex, r, "odometry")
        if len(odometry) < stop:
            raise DatasetError(
                f"{self._where(r, 'odometry')}: {len(odometry)} steps, states has {len(states)}"
            )
        for key, rows in (("poses", states), ("odometry", odometry)):
            out = rows[start:stop].copy()
            out[:, :2] *= res  # pixels -> metres
            out[:, 2] = wrap_angle(out[:, 2])
            item[key] = torch.from_numpy(out.astype(np.float32))
        for name in self.sensors:
            item[name] = self._frames(ex, r, name, start, stop)
        item["house"] = torch.tensor(r)
        item["trajectory"] = torch.tensor(self.records[r][3])
        item["start"] = torch.tensor(start)
        return item

    def close(self) -> None:
        """Nothing to close: every read opens and closes its file."""


def open_dataset(
    root: str | Path, split: str, **kwargs: Any
) -> TrajectoryDataset | TFRecordTrajectoryDataset:
    """The dataset of ``split`` under ``root``: the HDF5 :class:`TrajectoryDataset` when
    ``root/split`` holds house files, else a :class:`TFRecordTrajectoryDataset` of
    ``root/split/*.tfrecord(s)`` or of the authors' ``root/split.tfrecord(s)``.

    ``kwargs`` go to the dataset; ``generation`` and the TFRecord-only options are dropped
    for the reader that has no use for them.
    """
    from pfnets.data.dataset import TrajectoryDataset

    if split not in SPLITS:
        raise ValueError(f"split: expected one of {SPLITS}, got {split!r}")
    root = Path(root)
    folder = root / split
    if any(folder.glob("house-*.h5")):
        for key in ("steps", "resolution", "depth_scale", "image_size", "verify"):
            kwargs.pop(key, None)
        return TrajectoryDataset(root, split, **kwargs)
    kwargs.pop("generation", None)
    if folder.is_dir() and any(p.suffix in _SUFFIXES for p in folder.iterdir()):
        return TFRecordTrajectoryDataset(folder, **kwargs)
    for suffix in _SUFFIXES:
        if (root / f"{split}{suffix}").is_file():
            return TFRecordTrajectoryDataset(root / f"{split}{suffix}", **kwargs)
    raise DatasetError(
        f"{folder}: no house files (house-*.h5) and no TFRecord files ({split}/*.tfrecords or "
        f"{split}.tfrecords); generate the dataset first"
    )
