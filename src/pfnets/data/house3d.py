"""The PF-net authors' House3D trajectory schema: what their TFRecord records hold.

One ``tf.train.Example`` per trajectory, every feature a ``bytes_list``:
``map_wall``, ``map_door`` (8-bit PNG, indexed ``[x, y]``, 255 on walls / doors),
``map_roomtype`` (16-bit PNG, bit i = room category i), ``map_roomid`` (PNG, room
id per pixel), ``states`` and ``odometry`` (raw float32 (T, 3): x, y in pixels,
theta in radians), ``rgb`` and ``depth`` (one encoded image per step). The
conversion to pfnets' conventions is :class:`~pfnets.data.tfrecord.TFRecordTrajectoryDataset`'s
(``docs/tfrecord.md``). Here: the schema's constants, :func:`house3d_example`
(writes a record, for tests and converters) and the image decoding the reader uses.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from typing import Any

import numpy as np
from PIL import Image

from pfnets.data.example import encode_example
from pfnets.errors import DatasetError

__all__ = [
    "HOUSE3D_RESOLUTION",
    "TFRECORD_SENSORS",
    "house3d_example",
    "decode_image",
    "decode_gray",
    "full_scale",
]

#: The authors' maps: metres per pixel.
HOUSE3D_RESOLUTION = 0.02
#: The sensors the authors' files hold.
TFRECORD_SENSORS: tuple[str, ...] = ("rgb", "depth")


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


def decode_image(data: bytes, where: str) -> Image.Image:
    """The image encoded in ``data`` (any format Pillow reads); a DatasetError naming
    ``where`` when it is none."""
    try:
        img = Image.open(io.BytesIO(data))
        img.load()
    except (OSError, ValueError, Image.DecompressionBombError) as e:
        raise DatasetError(f"{where}: not a decodable image ({e})") from None
    return img


def decode_gray(data: bytes, where: str) -> np.ndarray:
    """A single-channel image as an integer array (X, Y), its bit depth kept."""
    img = decode_image(data, where)
    if img.mode == "1":
        return np.asarray(img, np.uint8) * np.uint8(255)
    if img.mode in ("L", "P", "I", "I;16", "I;16L", "I;16B"):
        return np.asarray(img)
    raise DatasetError(f"{where}: expected a single-channel image, got mode {img.mode}")


def full_scale(a: np.ndarray) -> int:
    """255 for 8-bit images, 65535 for deeper ones (Pillow reads 16-bit PNGs as I or I;16)."""
    return 255 if a.dtype == np.uint8 else 65535
