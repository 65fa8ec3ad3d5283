"""A floor plan built as a headless pybullet world, for rendering and ray casting.

Convention: pybullet's world frame is the plan's (metres, x right, y up, z up
from the floor). Each scene owns its own ``pybullet.DIRECT`` client, so scenes
in one process never share state, and nothing needs a display or a GPU.

The scene is the camera's alone (the LIDARs cast on grids of the plan,
:mod:`pfnets.world.lidar`), so its bodies are visuals only: triangle meshes with
UV coordinates in metres divided by the surface's pattern period, so a texture
tiles at the same physical scale on a 1 m and a 10 m wall (pybullet's own box
shape would stretch it per face); every surface of the same look is merged into
one mesh (one body); faces no camera can see are left out (:func:`visible_sides`,
:func:`covered_faces`, and the ``eye_height`` of :class:`HouseScene`), since the
tiny renderer transforms every triangle of the scene, seen or not.
"""

from __future__ import annotations

import itertools
import math
import os
import shutil
import tempfile
import weakref
from collections import defaultdict
from collections.abc import Sequence

import numpy as np
from PIL import Image

from pfnets.errors import ConfigError
from pfnets.world.bullet import pybullet
from pfnets.world.plan import Box3, FloorPlan, Rect, Surface

__all__ = ["HouseScene", "covered_faces", "texture_image", "visible_sides"]

_TEXTURE_PIXELS = 64


def texture_image(surface: Surface, pixels: int = _TEXTURE_PIXELS) -> np.ndarray:
    """The tileable texture of ``surface``: (pixels, pixels, 3) uint8, colour times pattern.

    Patterns are drawn from ``surface.texture_seed`` alone, so the same surface
    always gives the same bytes. One texture tile spans ``surface.scale`` metres.
    """
    rng = np.random.default_rng(surface.texture_seed)
    n = pixels
    v, u = np.mgrid[0:n, 0:n] / n  # tile coordinates in [0, 1)
    kind = surface.texture
    if kind == "plain":
        shade = np.ones((n, n))
    elif kind == "noise":
        coarse = rng.uniform(-1, 1, (8, 8))
        # Bilinear upsampling of a periodic coarse grid keeps the tile seamless.
        shade = 0.85 + 0.12 * _periodic_upsample(coarse, n) + 0.03 * rng.uniform(-1, 1, (n, n))
    elif kind == "stripes":
        shade = np.where((u * 4) % 1.0 < 0.5, 1.0, 0.8)
    elif kind == "checker":
        shade = np.where(((u * 2).astype(int) + (v * 2).astype(int)) % 2 == 0, 1.0, 0.72)
    elif kind == "planks":
        rows = 4
        plank = (v * rows).astype(int)
        offsets = rng.uniform(0, 1, rows)
        brightness = rng.uniform(0.78, 1.0, rows)
        seam = ((u + offsets[plank]) % 1.0 < 0.02) | ((v * rows) % 1.0 < 0.04)
        grain = 0.05 * np.sin(2 * np.pi * (u * 6 + rng.uniform(0, 1)) + 3 * v)
        shade = np.where(seam, 0.55, brightness[plank] + grain)
    elif kind == "tiles":
        grout = ((u * 2) % 1.0 < 0.05) | ((v * 2) % 1.0 < 0.05)
        shade = np.where(grout, 0.6, 1.0 - 0.05 * rng.uniform(0, 1, (n, n)))
    else:  # Surface validates its texture name; this guards future additions.
        raise ConfigError(f"unknown texture {kind!r}")
    rgb = np.clip(np.asarray(surface.color)[None, None, :] * shade[..., None], 0.0, 1.0)
    return (rgb * 255 + 0.5).astype(np.uint8)


def _periodic_upsample(coarse: np.ndarray, n: int) -> np.ndarray:
    """Bilinear upsampling of a (m, m) grid to (n, n), wrapping around the edges."""
    m = coarse.shape[0]
    t = np.arange(n) * m / n
    i0 = np.floor(t).astype(int)
    f = t - i0
    i1 = (i0 + 1) % m
    rows = coarse[i0] * (1 - f)[:, None] + coarse[i1] * f[:, None]
    return rows[:, i0] * (1 - f)[None, :] + rows[:, i1] * f[None, :]


class _Mesh:
    """Accumulates textured quads for one ``pybullet`` mesh."""

    def __init__(self) -> None:
        self.vertices: list[list[float]] = []
        self.normals: list[list[float]] = []
        self.uvs: list[list[float]] = []
        self.indices: list[int] = []

    def quad(self, corners: np.ndarray, normal: tuple[float, float, float], scale: float) -> None:
        """Add a planar quad with ``corners`` (4, 3) in counter-clockwise order seen from
        ``normal``'s side (two triangles); UVs are the two in-plane coordinates in metres /
        ``scale``.

        A quad is never cut into pieces: the tiny renderer (pybullet >= 3.2.5) clips
        triangles at the camera's near plane, and its cost grows with the number of
        triangles it transforms (every one in the scene, in view or not).
        """
        axis = int(np.argmax(np.abs(normal)))
        in_plane = [a for a in range(3) if a != axis]
        base = len(self.vertices)
        corners = np.asarray(corners, np.float64)
        self.vertices += corners.tolist()
        self.normals += [list(normal) for _ in range(4)]
        self.uvs += (corners[:, in_plane] / scale).tolist()
        self.indices += [base, base + 1, base + 2, base, base + 2, base + 3]

    def box(
        self,
        lo: np.ndarray,
        hi: np.ndarray,
        scale: float,
        bottom: bool = False,
        sides: Sequence[bool] = (True, True, True, True),
        top: bool = True,
    ) -> None:
        """Add the faces of the box [lo, hi]: ``sides`` says which of the -y, +y, -x, +x
        faces, ``top`` and ``bottom`` whether those (a face no camera can see is left out:
        the tiny renderer rasterizes every triangle in view, hidden or not)."""
        x0, y0, z0 = lo
        x1, y1, z1 = hi
        faces = (
            (np.array([[x0, y0, z0], [x1, y0, z0], [x1, y0, z1], [x0, y0, z1]]), (0, -1, 0)),
            (np.array([[x1, y1, z0], [x0, y1, z0], [x0, y1, z1], [x1, y1, z1]]), (0, 1, 0)),
            (np.array([[x0, y1, z0], [x0, y0, z0], [x0, y0, z1], [x0, y1, z1]]), (-1, 0, 0)),
            (np.array([[x1, y0, z0], [x1, y1, z0], [x1, y1, z1], [x1, y0, z1]]), (1, 0, 0)),
        )
        for (corners, normal), keep in zip(faces, sides, strict=True):
            if keep:
                self.quad(corners, normal, scale)
        if top:
            self.quad(
                np.array([[x0, y0, z1], [x1, y0, z1], [x1, y1, z1], [x0, y1, z1]]), (0, 0, 1), scale
            )
        if bottom:
            self.quad(
                np.array([[x0, y1, z0], [x1, y1, z0], [x1, y0, z0], [x0, y0, z0]]),
                (0, 0, -1),
                scale,
            )


def covered_faces(boxes: np.ndarray, occluders: np.ndarray, skip: np.ndarray) -> np.ndarray:
    """Which faces of each box lie against the outside of an occluder, hence are never seen.

    Args:
        boxes: (n, 2, 3) lower and upper corners (metres).
        occluders: (m, 2, 3) corners of solid boxes no camera is ever inside.
        skip: (n,) the occluder index of each box itself (-1: none), never its own occluder.

    Returns:
        (n, 6) bool in the face order -y, +y, -x, +x, +z, -z: True where the occluders
        together hold the whole face's front (a slab at least 1 mm deep in front of it):
        a ray reaching the face from a camera would have to pass through an occluder,
        whose faces in front are drawn (theirs lie against no occluder there), so the
        depth test would hide it. The cover is tested exactly (no sampling): over the cells
        cut by the occluders' edges.
    """
    depth = 1e-3
    result = np.zeros((len(boxes), 6), bool)
    if not len(occluders) or not len(boxes):
        return result
    lo, hi = boxes[:, 0, None], boxes[:, 1, None]  # (n, 1, 3)
    olo, ohi = occluders[None, :, 0], occluders[None, :, 1]  # (1, m, 3)
    own = np.zeros((len(boxes), len(occluders)), bool)
    own[np.flatnonzero(skip >= 0), skip[skip >= 0]] = True
    for f, (axis, upper) in enumerate(((1, 0), (1, 1), (0, 0), (0, 1), (2, 1), (2, 0))):
        if upper:
            at = hi[..., axis]
            holds = (olo[..., axis] <= at + 1e-9) & (ohi[..., axis] >= at + depth)
        else:
            at = lo[..., axis]
            holds = (ohi[..., axis] >= at - 1e-9) & (olo[..., axis] <= at - depth)
        plane = [k for k in range(3) if k != axis]
        holds &= ((olo[..., plane] < hi[..., plane]) & (ohi[..., plane] > lo[..., plane])).all(-1)
        holds &= ~own
        # Mostly one occluder holds the whole face; else the exact test over several.
        whole = holds & (
            (olo[..., plane] <= lo[..., plane]) & (ohi[..., plane] >= hi[..., plane])
        ).all(-1)
        result[:, f] = whole.any(1)
        for i in np.flatnonzero(holds.any(1) & ~result[:, f]):
            k = holds[i]
            result[i, f] = _rects_cover(
                boxes[i, 0, plane],
                boxes[i, 1, plane],
                occluders[k, 0][:, plane],
                occluders[k, 1][:, plane],
            )
    return result


def _rects_cover(lo: np.ndarray, hi: np.ndarray, rlo: np.ndarray, rhi: np.ndarray) -> bool:
    """Whether the rectangles [rlo, rhi] (k, 2) together cover the rectangle [lo, hi] (2,).

    Exact: the rectangles' edges cut [lo, hi] into cells, each inside or outside every
    rectangle; the centre of each cell is tested. (Plain Python: k is a handful.)
    """
    rects = [
        (float(a), float(b), float(c), float(d)) for (a, b), (c, d) in zip(rlo, rhi, strict=True)
    ]
    u0, v0, u1, v1 = float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])
    us = sorted({u0, u1, *(min(max(x, u0), u1) for r in rects for x in (r[0], r[2]))})
    vs = sorted({v0, v1, *(min(max(x, v0), v1) for r in rects for x in (r[1], r[3]))})
    for ua, ub in itertools.pairwise(us):
        u = (ua + ub) / 2
        for va, vb in itertools.pairwise(vs):
            v = (va + vb) / 2
            if not any(r[0] < u < r[2] and r[1] < v < r[3] for r in rects):
                return False
    return True


def visible_sides(plan: FloorPlan) -> list[tuple[bool, bool, bool, bool]]:
    """For each wall of ``plan``, whether its -y, +y, -x, +x faces can be seen from inside.

    A face is hidden when every point just in front of it (5 cm, every 10 cm along
    it) is outside the building or inside another wall at least as tall: the outer
    faces of the exterior walls, the faces where two walls meet.
    """
    walls = plan.walls
    lo = np.array([[w.rect.x0, w.rect.y0] for w in walls])
    hi = np.array([[w.rect.x1, w.rect.y1] for w in walls])
    heights = np.array([w.height for w in walls])
    out_lo = np.array([[r.x0, r.y0] for r in plan.outline])
    out_hi = np.array([[r.x1, r.y1] for r in plan.outline])
    result = []
    for i, w in enumerate(walls):
        r = w.rect
        flags = []
        for axis, at in ((1, r.y0 - 0.05), (1, r.y1 + 0.05), (0, r.x0 - 0.05), (0, r.x1 + 0.05)):
            a0, a1 = (r.x0, r.x1) if axis == 1 else (r.y0, r.y1)
            n = max(2, int(np.ceil((a1 - a0) / 0.1)))
            t = np.linspace(a0 + 0.01, a1 - 0.01, n)
            pts = np.stack([t, np.full(n, at)] if axis == 1 else [np.full(n, at), t], axis=1)
            in_outline = (pts[:, None] > out_lo) & (pts[:, None] < out_hi)
            inside = np.any(np.all(in_outline, axis=-1), axis=1)
            covered = ((pts[:, None] > lo) & (pts[:, None] < hi)).all(-1)
            covered &= (heights >= w.height)[None]
            covered[:, i] = False
            flags.append(bool((inside & ~covered.any(axis=1)).any()))
        result.append((flags[0], flags[1], flags[2], flags[3]))
    return result


class HouseScene:
    """A floor plan as a pybullet world: textured walls, floors, ceiling and furniture.

    Use as a context manager (or call :meth:`close`) to free the pybullet
    client and the scene's temporary texture files.

    Args:
        plan: the house.
        furniture: whether to build the furniture and the wall details (False keeps
            walls, fixtures, floors and ceiling; the house as the map shows it is the
            scene of ``plan.as_mapped()``).
        eye_height: the height (metres) of every camera that will render the scene,
            or None for any height. Given, the horizontal faces that face away from
            every eye at that height are left out (tops at or above it, bottoms at or
            below it): the renderer would cull each of them as a back face anyway, but
            only after transforming it, so the images are the same, faster.
    """

    def __init__(
        self, plan: FloorPlan, furniture: bool = True, eye_height: float | None = None
    ) -> None:
        self.plan = plan
        self.eye_height = eye_height
        self.client = pybullet.connect(pybullet.DIRECT)
        self._texture_dir = tempfile.mkdtemp(prefix="pfnets-textures-")
        # A forgotten scene must not leak a pybullet client (or its texture files) for the
        # life of the process: released when the scene is collected, or at exit.
        self._release = weakref.finalize(self, _release_scene, self.client, self._texture_dir)
        self._textures: dict[Surface, int] = {}
        # The rooms' pieces: footprint corners (4, 2), their bodies, whether shown.
        self._pieces: list[np.ndarray] = []
        self._piece_bodies: list[list[int]] = []
        self._piece_shown = np.zeros(0, bool)
        self._piece_corners = np.zeros((0, 4, 2))
        try:
            self._build(furniture)
        except BaseException:
            self.close()
            raise

    # -- construction ----------------------------------------------------------------------
    def _texture(self, surface: Surface) -> int:
        if surface not in self._textures:
            path = os.path.join(self._texture_dir, f"{len(self._textures)}.bmp")
            # An uncompressed bitmap: the same pixels as a PNG, without the encoder's time.
            Image.fromarray(texture_image(surface)).save(path)
            self._textures[surface] = pybullet.loadTexture(path, physicsClientId=self.client)
        return self._textures[surface]

    def _add_body(self, mesh: _Mesh, surface: Surface) -> int:
        """One static body of no collision shape: ``mesh`` textured with ``surface``.
        Returns the body's id."""
        visual = pybullet.createVisualShape(
            pybullet.GEOM_MESH,
            vertices=mesh.vertices,
            indices=mesh.indices,
            uvs=mesh.uvs,
            normals=mesh.normals,
            physicsClientId=self.client,
        )
        body = pybullet.createMultiBody(
            baseMass=0, baseVisualShapeIndex=visual, physicsClientId=self.client
        )
        pybullet.changeVisualShape(
            body, -1, textureUniqueId=self._texture(surface), physicsClientId=self.client
        )
        return body

    def _build(self, furniture: bool) -> None:
        """Add the plan's bodies: walls, then floors and ceiling, then (if ``furniture``)
        the rooms' pieces (in this order, so the body ids are always the same)."""
        self._build_walls()
        self._build_floors()
        if furniture:
            self._build_pieces()

    def _build_walls(self) -> None:
        """One body per wall surface: every wall's visible faces (built-ins included)."""
        plan = self.plan
        meshes: dict[Surface, _Mesh] = defaultdict(_Mesh)
        for wall, sides in zip(plan.walls, visible_sides(plan), strict=True):
            lo = np.array([wall.rect.x0, wall.rect.y0, 0.0])
            hi = np.array([wall.rect.x1, wall.rect.y1, wall.height])
            # A wall's top under the ceiling is never seen; a counter's is.
            top = wall.height < plan.wall_height and self._sees_top(wall.height)
            meshes[wall.surface].box(lo, hi, wall.surface.scale, sides=sides, top=top)
        for surface, mesh in meshes.items():
            self._add_body(mesh, surface)

    def _build_floors(self) -> None:
        """One body per floor surface (the rooms' and the door openings', each door with
        its first room's floor), and the ceiling over the outline."""
        plan = self.plan
        meshes: dict[Surface, _Mesh] = defaultdict(_Mesh)
        rooms = {room.id: room for room in plan.rooms}
        floors = [(room.rect, room.floor) for room in plan.rooms]
        floors += [(door.rect, rooms[door.rooms[0]].floor) for door in plan.doors]
        for rect, surface in floors:
            meshes[surface].quad(_horizontal(rect, 0.0, up=True), (0, 0, 1), surface.scale)
        for rect in plan.outline:  # the walls stand inside the outline
            meshes[plan.ceiling].quad(
                _horizontal(rect, plan.wall_height, up=False), (0, 0, -1), plan.ceiling.scale
            )
        for surface, mesh in meshes.items():
            self._add_body(mesh, surface)

    def _build_pieces(self) -> None:
        """The furniture and the wall details, less the faces that lie against a wall or a
        piece of furniture (:func:`covered_faces`): for a known eye height, one group of
        bodies per room (``_pieces``, ``_piece_bodies``), else one group of them all."""
        plan = self.plan
        items = plan.furniture + plan.details
        parts = [part for item in items for part in item.parts]
        bounds = np.array([_box_bounds(part) for part in parts]).reshape(-1, 2, 3)
        hidden = covered_faces(bounds, *_occluders(plan, bounds))
        # Visuals: for a known eye height each room's pieces are bodies of their own,
        # hidden while they lie outside the camera's view (:meth:`show_in_view`).
        by_room: dict[int, list[int]] = defaultdict(list)  # items' indices by room
        for n, item in enumerate(items):
            by_room[item.room if self.eye_height is not None else -1].append(n)
        start = np.cumsum([0] + [len(item.parts) for item in items])  # parts' index
        for room_items in by_room.values():
            meshes: dict[Surface, _Mesh] = defaultdict(_Mesh)
            for j in (start[n] + k for n in room_items for k in range(len(items[n].parts))):
                part, (lo, hi), faces = parts[j], bounds[j], hidden[j]
                # Every part is textured (by default a faint noise of its colour):
                # pybullet's untextured meshes ignore their colour in the tiny renderer.
                surface = part.surface
                meshes[surface].box(
                    lo,
                    hi,
                    surface.scale,
                    sides=~faces[:4],
                    bottom=part.z0 > 0.0 and self._sees_bottom(part.z0) and not faces[5],
                    top=self._sees_top(part.z1) and not faces[4],
                )
            bodies = [self._add_body(m, surface) for surface, m in meshes.items() if m.indices]
            if bodies:
                footprint = np.array(
                    [[p.x0, p.y0, p.x1, p.y1] for n in room_items for p in items[n].parts]
                )
                x0, y0 = footprint[:, :2].min(0)
                x1, y1 = footprint[:, 2:].max(0)
                self._pieces.append(np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]]))
                self._piece_bodies.append(bodies)
        self._piece_shown = np.ones(len(self._pieces), bool)
        self._piece_corners = np.array(self._pieces).reshape(-1, 4, 2)

    def show_in_view(self, x: float, y: float, theta: float, tan_half_fov: float) -> None:
        """Hide the rooms' pieces (furniture and details) that a camera at (x, y) looking
        along ``theta`` cannot see, show the others: those whose footprint lies wholly
        beside the horizontal field of view (``tan_half_fov`` = tan of half its angle) or
        behind the camera. The renderer would transform each of their triangles and draw
        no pixel of them; a hidden body (zero alpha) costs it nothing. Only a scene with
        an ``eye_height`` has the pieces room by room (else this is a no-op).
        """
        if not self._pieces or self.eye_height is None:
            return
        c, s = math.cos(theta), math.sin(theta)
        corners = self._piece_corners - (x, y)  # (G, 4, 2)
        ahead = corners[..., 0] * c + corners[..., 1] * s
        left = corners[..., 1] * c - corners[..., 0] * s
        # A margin of 2 % on the field's edges: no pixel is lost to rounding.
        reach = ahead * tan_half_fov * 1.02 + 1e-6
        outside = np.asarray((ahead <= 0).all(1) | (left > reach).all(1) | (-left > reach).all(1))
        for g in np.flatnonzero(outside == self._piece_shown):
            alpha = 0.0 if outside[g] else 1.0
            for body in self._piece_bodies[g]:
                pybullet.changeVisualShape(
                    body, -1, rgbaColor=[1, 1, 1, alpha], physicsClientId=self.client
                )
        self._piece_shown = ~outside

    def _sees_top(self, z: float) -> bool:
        """Whether a camera can see an upward face at height ``z`` (from above it)."""
        return self.eye_height is None or z < self.eye_height

    def _sees_bottom(self, z: float) -> bool:
        """Whether a camera can see a downward face at height ``z`` (from below it)."""
        return self.eye_height is None or z > self.eye_height

    # -- lifetime --------------------------------------------------------------------------
    def close(self) -> None:
        """Disconnect the pybullet client and delete the scene's texture files (once)."""
        self._release()
        self.client = -1

    def __enter__(self) -> HouseScene:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _release_scene(client: int, texture_dir: str) -> None:
    """Disconnect pybullet ``client`` and delete ``texture_dir`` (a scene's finalizer)."""
    if client >= 0:  # connect returns -1 when it fails
        pybullet.disconnect(physicsClientId=client)
    shutil.rmtree(texture_dir, ignore_errors=True)


def _horizontal(rect: Rect, z: float, up: bool) -> np.ndarray:
    """The 4 corners of ``rect`` at height z, counter-clockwise seen from above (up) or below."""
    corners = np.array(
        [[rect.x0, rect.y0, z], [rect.x1, rect.y0, z], [rect.x1, rect.y1, z], [rect.x0, rect.y1, z]]
    )
    return corners if up else corners[::-1].copy()


def _occluders(plan: FloorPlan, parts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The solid boxes (m, 2, 3) no camera is ever inside, for :func:`covered_faces` of
    ``parts`` (n, 2, 3) (the furniture's parts, then the details'), and each part's index
    among them (-1: not one). Walls and furniture qualify: the robot's free space keeps out
    of both. Wall details do not (the free space ignores them)."""
    walls = [((w.rect.x0, w.rect.y0, 0.0), (w.rect.x1, w.rect.y1, w.height)) for w in plan.walls]
    n_furniture = sum(len(f.parts) for f in plan.furniture)
    occluders = np.concatenate(
        [np.array(walls, float).reshape(-1, 2, 3), parts[:n_furniture]], axis=0
    )
    skip = np.full(len(parts), -1)
    skip[:n_furniture] = len(walls) + np.arange(n_furniture)
    return occluders, skip


def _box_bounds(part: Box3) -> tuple[np.ndarray, np.ndarray]:
    return np.array([part.x0, part.y0, part.z0]), np.array([part.x1, part.y1, part.z1])
