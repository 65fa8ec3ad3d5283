"""Occupancy maps in the ROS map_server format: a YAML file beside a PGM or PNG image.

The YAML fields (all required but ``mode``, as map_server reads them):
``image`` (path, relative to the YAML's folder), ``resolution`` (metres per pixel),
``origin`` ([x, y, yaw]: the world pose of the image's lower-left pixel, yaw
counter-clockwise; a rotated map is read into the axis-aligned grid that holds it,
:func:`axis_aligned`), ``negate`` (0 or 1), ``occupied_thresh`` and ``free_thresh`` (occupancy
probabilities) and ``mode`` (``trinary``, the default, ``scale`` or ``raw``).

A pixel value v (0..255, colour images averaged over their channels) reads as the
occupancy probability p = (255 - v) / 255 (v / 255 with ``negate: 1``); p above
``occupied_thresh`` is occupied (100), below ``free_thresh`` free (0), in between
unknown (-1) in ``trinary`` mode or 0..99 linearly in ``scale`` mode; ``raw`` takes
v itself (0..100, anything above is unknown). The image's first row is the map's
top (largest y); :class:`OccupancyMap` stores rows bottom-up, as every pfnets map
(row 0 at the origin), so reading flips the rows and writing flips them back.

Writing produces map_saver's trinary image (occupied 0, free 254, unknown 205) and a
YAML that map_server reads; it adds ``size: [width, height]``, which map_server
ignores and this reader checks against the image.
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from PIL import Image, UnidentifiedImageError

from pfnets.atomic import atomic_write_bytes, atomic_write_text
from pfnets.errors import ConfigError, MapFileError, ShapeError

__all__ = [
    "OccupancyMap",
    "axis_aligned",
    "read_ros_map",
    "write_ros_map",
    "OCCUPIED",
    "FREE",
    "UNKNOWN",
]

OCCUPIED, FREE, UNKNOWN = 100, 0, -1
_MODES = ("trinary", "scale", "raw")
_REQUIRED = ("image", "resolution", "origin", "negate", "occupied_thresh", "free_thresh")


@dataclass(frozen=True)
class OccupancyMap:
    """An occupancy grid (ROS OccupancyGrid values), rows bottom-up.

    Attributes:
        occupancy: (H, W) int8: 100 occupied, 0 free, -1 unknown (1..99 in ``scale``
            maps); pixel (row v, column u) covers x in origin_x + [u, u + 1) res and
            y in origin_y + [v, v + 1) res.
        resolution: metres per pixel.
        origin: (x, y) metres, the world position of pixel (0, 0)'s lower-left corner.
        occupied_thresh, free_thresh: the probabilities the map was read with (kept
            for writing it back).
    """

    occupancy: np.ndarray
    resolution: float
    origin: tuple[float, float] = (0.0, 0.0)
    occupied_thresh: float = 0.65
    free_thresh: float = 0.196

    def __post_init__(self) -> None:
        if self.occupancy.ndim != 2 or self.occupancy.size == 0:
            raise ShapeError(
                f"occupancy: expected a non-empty (H, W) grid, got {self.occupancy.shape}"
            )
        if not self.resolution > 0:
            raise MapFileError(f"resolution: expected > 0 m per pixel, got {self.resolution}")

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) pixels."""
        return self.occupancy.shape

    @property
    def walls(self) -> np.ndarray:
        """(H, W) bool: occupied pixels."""
        return self.occupancy > 100 * self.occupied_thresh

    @property
    def free(self) -> np.ndarray:
        """(H, W) bool: pixels known to be free."""
        return (self.occupancy >= 0) & (self.occupancy < 100 * self.free_thresh)

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) metres (for ``imshow(extent=..., origin='lower')``)."""
        h, w = self.shape
        x0, y0 = self.origin
        return x0, x0 + w * self.resolution, y0, y0 + h * self.resolution

    def resampled(self, resolution: float) -> OccupancyMap:
        """The same map at ``resolution`` metres per pixel (each new pixel takes the value
        of the old pixel under its centre), same origin."""
        if not resolution > 0:
            raise ConfigError(f"resolution: expected > 0 m per pixel, got {resolution}")
        h, w = self.shape
        rows = int(round(h * self.resolution / resolution))
        cols = int(round(w * self.resolution / resolution))
        v = np.minimum(((np.arange(rows) + 0.5) * resolution / self.resolution).astype(int), h - 1)
        u = np.minimum(((np.arange(cols) + 0.5) * resolution / self.resolution).astype(int), w - 1)
        occ = np.ascontiguousarray(self.occupancy[v[:, None], u[None, :]])
        return OccupancyMap(occ, resolution, self.origin, self.occupied_thresh, self.free_thresh)


def _field(doc: dict, name: str, path: Path, kind: type, lo: float | None = None) -> Any:
    value = doc[name]
    try:
        if kind is float:
            out = float(value)
            if not math.isfinite(out) or (lo is not None and out < lo):
                raise ValueError
            return out
        if kind is int:
            return int(value)
    except (TypeError, ValueError):
        pass
    raise MapFileError(
        f"{path}: field {name!r}: expected a finite number"
        f"{f' >= {lo}' if lo is not None else ''}, got {value!r}"
    )


def _load_yaml(path: Path) -> dict:
    if not path.is_file():
        raise MapFileError(f"{path}: no such map file")
    try:
        doc = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f":{mark.line + 1}" if mark is not None else ""
        problem = getattr(e, "problem", None) or str(e).splitlines()[0]
        raise MapFileError(f"{path}{where}: malformed YAML ({problem})") from None
    except UnicodeDecodeError:
        raise MapFileError(f"{path}: not a text (YAML) file") from None
    if not isinstance(doc, dict):
        raise MapFileError(
            f"{path}: expected a YAML mapping of map_server fields, got {type(doc).__name__}"
        )
    missing = [k for k in _REQUIRED if k not in doc]
    if missing:
        raise MapFileError(
            f"{path}: missing field(s) {missing}; map_server needs {list(_REQUIRED)}"
        )
    return doc


def _load_image(path: Path, yaml_path: Path) -> np.ndarray:
    """(H, W) float64 0..255, rows top-down as in the file."""
    if not path.is_file():
        raise MapFileError(f"{yaml_path}: field 'image': no such file {path}")
    try:
        with Image.open(path) as im:
            im.load()
            array = np.asarray(im)
    except (UnidentifiedImageError, OSError, SyntaxError) as e:
        raise MapFileError(f"{path}: not a readable PGM/PNG image ({e})") from None
    if array.ndim == 3:  # colour: map_server averages the colour channels (alpha dropped)
        array = array[..., :3].mean(-1) if array.shape[-1] >= 3 else array[..., 0]
    if array.dtype == np.uint16 or array.max(initial=0) > 255:
        raise MapFileError(f"{path}: expected an 8-bit image, got {array.dtype}")
    return array.astype(np.float64)


def read_ros_map(path: str | Path) -> OccupancyMap:
    """Read a map_server YAML and its image into an :class:`OccupancyMap`.

    Raises :class:`~pfnets.errors.MapFileError` (naming the file, the field or the
    YAML line) on a missing file, malformed YAML, a missing or bad field, an
    unreadable image, or an image whose size differs from the YAML's ``size``.
    """
    path = Path(path)
    doc = _load_yaml(path)
    resolution = _field(doc, "resolution", path, float, 0.0)
    if resolution <= 0:
        raise MapFileError(
            f"{path}: field 'resolution': expected > 0 m per pixel, got {resolution}"
        )
    origin = doc["origin"]
    if not (isinstance(origin, list) and len(origin) == 3):
        raise MapFileError(f"{path}: field 'origin': expected [x, y, yaw], got {origin!r}")
    ox, oy, yaw = (_field({"origin": v}, "origin", path, float) for v in origin)
    negate = _field(doc, "negate", path, int)
    if negate not in (0, 1):
        raise MapFileError(f"{path}: field 'negate': expected 0 or 1, got {doc['negate']!r}")
    occ = _field(doc, "occupied_thresh", path, float, 0.0)
    free = _field(doc, "free_thresh", path, float, 0.0)
    if not 0 <= free < occ <= 1:
        raise MapFileError(
            f"{path}: fields 'free_thresh', 'occupied_thresh': expected 0 <= "
            f"free < occupied <= 1, got {free}, {occ}"
        )
    mode = doc.get("mode", "trinary")
    if mode not in _MODES:
        raise MapFileError(f"{path}: field 'mode': expected one of {list(_MODES)}, got {mode!r}")
    if not isinstance(doc["image"], str) or not doc["image"]:
        raise MapFileError(f"{path}: field 'image': expected a file name, got {doc['image']!r}")
    image_path = Path(doc["image"])
    if not image_path.is_absolute():
        image_path = path.parent / image_path
    v = _load_image(image_path, path)
    if "size" in doc:
        want = doc["size"]
        if list(want) != [v.shape[1], v.shape[0]]:
            raise MapFileError(
                f"{path}: field 'size' says {want} (width, height) but "
                f"{image_path.name} is {[v.shape[1], v.shape[0]]}"
            )
    if mode == "raw":
        grid = np.where(v > 100, UNKNOWN, v)
    else:
        p = v / 255.0 if negate else (255.0 - v) / 255.0
        middle = UNKNOWN if mode == "trinary" else np.rint(99 * (p - free) / (occ - free))
        grid = np.where(p > occ, OCCUPIED, np.where(p < free, FREE, middle))
    rows_up = np.flipud(grid).astype(np.int8)
    if abs(yaw) > 1e-9:
        rows_up, (ox, oy) = axis_aligned(rows_up, resolution, (ox, oy), yaw)
    return OccupancyMap(np.ascontiguousarray(rows_up), resolution, (ox, oy), occ, free)


def axis_aligned(
    occupancy: np.ndarray, resolution: float, origin: tuple[float, float], yaw: float
) -> tuple[np.ndarray, tuple[float, float]]:
    """A grid turned by ``yaw`` (rad, counter-clockwise) about its lower-left corner at
    ``origin`` (x, y metres), resampled into the world-aligned grid of the same
    resolution that covers it (nearest pixel: each new pixel takes the turned pixel under
    its centre; unknown outside it). Returns (that grid (H', W') int8 rows bottom-up,
    its origin)."""
    h, w = occupancy.shape
    c, s = math.cos(yaw), math.sin(yaw)
    corners = np.array([[0, 0], [w, 0], [0, h], [w, h]], np.float64) * resolution
    world = corners @ np.array([[c, s], [-s, c]]) + np.asarray(origin)
    lo, hi = world.min(0), world.max(0)
    cols, rows = np.maximum(np.ceil((hi - lo) / resolution - 1e-9).astype(int), 1)
    x = lo[0] + (np.arange(cols) + 0.5) * resolution - origin[0]
    y = lo[1] + (np.arange(rows) + 0.5) * resolution - origin[1]
    # Each new centre in the turned grid's own frame (the inverse rotation).
    u = np.floor((c * x[None, :] + s * y[:, None]) / resolution).astype(np.int64)
    v = np.floor((-s * x[None, :] + c * y[:, None]) / resolution).astype(np.int64)
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    out = np.full((rows, cols), UNKNOWN, np.int8)
    out[inside] = occupancy[v[inside], u[inside]]
    return out, (float(lo[0]), float(lo[1]))


def write_ros_map(grid: OccupancyMap, path: str | Path, image_format: str = "pgm") -> Path:
    """Write ``grid`` as ``path`` (YAML) and an image beside it (same stem, ``.pgm`` or
    ``.png``), trinary, each file atomically (image first). Returns the image's path."""
    path = Path(path)
    if image_format not in ("pgm", "png"):
        raise ConfigError(f"image_format: expected 'pgm' or 'png', got {image_format!r}")
    image_path = path.with_suffix(f".{image_format}")
    pixels = np.full(grid.shape, 205, np.uint8)  # map_saver's values
    pixels[grid.free] = 254
    pixels[grid.walls] = 0
    buffer = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(np.flipud(pixels)), mode="L").save(
        buffer, format="PPM" if image_format == "pgm" else "PNG"
    )
    atomic_write_bytes(image_path, buffer.getvalue())
    h, w = grid.shape
    text = (
        f"image: {image_path.name}\n"
        f"resolution: {grid.resolution!r}\n"
        f"origin: [{grid.origin[0]!r}, {grid.origin[1]!r}, 0.0]\n"
        f"negate: 0\n"
        f"occupied_thresh: {grid.occupied_thresh!r}\n"
        f"free_thresh: {grid.free_thresh!r}\n"
        f"mode: trinary\n"
        f"size: [{w}, {h}]  # width, height in pixels (pfnets; map_server ignores it)\n"
    )
    atomic_write_text(path, text)
    return image_path
