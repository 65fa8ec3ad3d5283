"""Local maps: the spatial transformer against a direct NumPy/SciPy crop-and-rotate."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from scipy import ndimage

from pfnets.localization import (
    LOCAL_MAP_CELL,
    LOCAL_MAP_SIZE,
    LocalMaps,
    box_filter_taps,
    local_maps,
    prepare_map,
)

RES = 0.02
S = LOCAL_MAP_SIZE


def one_map(
    height: int, width: int, boxes: list[tuple[float, float, float, float]]
) -> torch.Tensor:
    """(1, 1, H, W) map at 2 cm with walls on the world boxes (x0, y0, x1, y1), origin (0, 0)."""
    m = torch.zeros(1, 1, height, width)
    for x0, y0, x1, y1 in boxes:
        m[0, 0, round(y0 / RES) : round(y1 / RES), round(x0 / RES) : round(x1 / RES)] = 1
    return m


def prepared(m: torch.Tensor, origin=(0.0, 0.0), size=None, res=RES):
    b = m.shape[0]
    size = torch.tensor([m.shape[-2:]] * b) if size is None else torch.tensor(size)
    return prepare_map(m, size, torch.full((b,), res), torch.tensor([origin] * b))


def reference_local_map(
    grid: np.ndarray, valid_hw: tuple[int, int], pose, origin=(0.0, 0.0), res=RES
) -> np.ndarray:
    """Direct crop-and-rotate: scale, mask, box-filter (SciPy), bilinear-sample (SciPy).

    ``grid`` (H, W) in {0, 1}; returns (S, S), row 0 furthest ahead, column 0 leftmost.
    """
    h, w = grid.shape
    scaled = 2.0 * grid.astype(np.float64) - 1.0
    scaled[valid_hw[0] :, :] = 0.0
    scaled[:, valid_hw[1] :] = 0.0
    taps = box_filter_taps(torch.tensor([LOCAL_MAP_CELL / res])).double().numpy()[0]
    filtered = ndimage.convolve1d(scaled, taps, axis=0, mode="constant")
    filtered = ndimage.convolve1d(filtered, taps, axis=1, mode="constant")
    filtered[valid_hw[0] :, :] = 0.0
    filtered[:, valid_hw[1] :] = 0.0
    x, y, theta = pose
    out = np.zeros((S, S))
    rotation = np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])
    for i in range(S):
        for j in range(S):
            ahead, left = (S - i - 0.5) * LOCAL_MAP_CELL, ((S - 1) / 2 - j) * LOCAL_MAP_CELL
            wx, wy = np.array([x, y]) + rotation @ np.array([ahead, left])
            # pixel (v, u) has its centre at index coordinate (v, u): subtract half a pixel.
            u = (wx - origin[0]) / res - 0.5
            v = (wy - origin[1]) / res - 0.5
            out[i, j] = ndimage.map_coordinates(
                filtered, [[v], [u]], order=1, mode="grid-constant", cval=0.0
            )[0]
    return out


def test_box_filter_taps():
    taps = box_filter_taps(torch.tensor([8.0, 1.0, 3.0, 2.5]))
    assert taps.shape == (4, 9)
    torch.testing.assert_close(taps.sum(1), torch.ones(4))
    expected = torch.tensor([0.5, 1, 1, 1, 1, 1, 1, 1, 0.5]) / 8
    torch.testing.assert_close(taps[0], expected)
    torch.testing.assert_close(taps[1], F.one_hot(torch.tensor(4), 9).float())
    torch.testing.assert_close(taps[2, 3:6], torch.full((3,), 1 / 3))
    # width 2.5: the box [-1.25, 1.25] covers 3/4 of the pixels at +-1 and none further.
    torch.testing.assert_close(taps[3], torch.tensor([0, 0, 0, 0.75, 1, 0.75, 0, 0, 0]) / 2.5)


def test_prepare_map_scales_masks_and_averages_over_a_cell():
    m = one_map(120, 150, [(1.0, 1.0, 1.1, 2.0)])  # a 10 cm wall, 1 m long, along y
    p = prepared(m, size=[[100, 140]])
    assert p.maps.shape == (1, 1, 120, 150)
    # In free space -1; in padding 0; on the wall's axis (x = 1.05 m) the 16 cm box holds
    # 10 cm of wall: 2 * 10/16 - 1 = 0.25.
    assert p.maps[0, 0, 20, 20] == pytest.approx(-1.0)
    assert p.maps[0, 0, 110, 20] == pytest.approx(0.0)
    assert p.maps[0, 0, 20, 145] == pytest.approx(0.0)
    assert p.maps[0, 0, 75, 52].item() == pytest.approx(2 * 10 / 16 - 1, abs=1e-6)


@pytest.mark.parametrize(
    "pose",
    [
        (2.0, 1.5, 0.0),
        (2.31, 1.77, 0.7),
        (1.13, 2.2, -2.4),
        (2.9, 0.4, math.pi / 2),
        (0.3, 0.2, 3.0),
    ],
)
def test_matches_direct_crop_and_rotate(pose):
    rng = np.random.default_rng(0)
    grid = (rng.random((150, 200)) < 0.03).astype(np.float32)
    grid[60:65, 30:170] = 1  # a 10 cm wall along x
    grid[20:140, 120:124] = 1  # an 8 cm wall along y
    valid = (140, 190)
    p = prepared(torch.from_numpy(grid)[None, None], origin=(0.0, 0.0), size=[valid])
    ours = local_maps(p, torch.tensor([[pose]], dtype=torch.float32))[0, 0, 0].double().numpy()
    expected = reference_local_map(grid, valid, pose)
    np.testing.assert_allclose(ours, expected, atol=2e-5)


def test_origin_offset_and_functional_vs_module():
    grid = np.zeros((100, 100), np.float32)
    grid[40:45, 10:90] = 1
    origin = (-3.2, 5.7)
    pose = (-3.2 + 1.0, 5.7 + 0.3, 1.3)
    p = prepared(torch.from_numpy(grid)[None, None], origin=origin)
    states = torch.tensor([[pose]], dtype=torch.float32)
    ours = local_maps(p, states)[0, 0, 0].double().numpy()
    np.testing.assert_allclose(ours, reference_local_map(grid, (100, 100), pose, origin), atol=2e-5)
    module = LocalMaps()
    torch.testing.assert_close(
        module(module.prepare(*_inputs(grid, origin)), states), local_maps(p, states)
    )


def _inputs(grid: np.ndarray, origin):
    m = torch.from_numpy(grid)[None, None]
    return m, torch.tensor([grid.shape]), torch.tensor([RES]), torch.tensor([origin])


@pytest.mark.parametrize("angle_deg", [0.0, 30.0, 45.0, 77.0])
def test_thin_wall_never_vanishes(angle_deg):
    """A 10 cm wall, perpendicular to the heading, at every sub-cell offset: always visible."""
    angle = math.radians(angle_deg)
    big = 400  # 8 m x 8 m
    yy, xx = np.mgrid[0:big, 0:big]
    centre = np.array([4.0, 4.0])
    normal = np.array([math.cos(angle), math.sin(angle)])
    # Pixel centres within 5 cm of the line through the map centre with this normal.
    dist = (xx + 0.5) * RES * normal[0] + (yy + 0.5) * RES * normal[1] - centre @ normal
    grid = (np.abs(dist) < 0.05).astype(np.float32)
    p = prepared(torch.from_numpy(grid)[None, None])
    unfiltered = prepare_map(
        torch.from_numpy(grid)[None, None],
        torch.tensor([[big, big]]),
        torch.tensor([RES]),
        torch.zeros(1, 2),
        cell=RES,
    )
    offsets = np.arange(0.0, LOCAL_MAP_CELL, 0.02)  # 0 .. 14 cm in 2 cm steps
    # Particles facing the wall (heading = the normal), 2 m (+ offset) before it.
    poses = [(*(centre - (2.0 + o) * normal), angle) for o in offsets]
    states = torch.tensor([poses], dtype=torch.float32)
    ours = local_maps(p, states)[0, :, 0]  # (K, S, S)
    ahead = (S - torch.arange(S) - 0.5) * LOCAL_MAP_CELL
    near = (ahead - 2.0 - torch.tensor(offsets, dtype=torch.float32)[:, None]).abs() < 0.3  # (K, S)
    # The two cells straddling the wall get at least 5/16 of wall between them (-0.375 on
    # the -1..1 scale); free cells read -1. Every column shows the wall.
    wall_rows = torch.where(near[:, :, None], ours, torch.full_like(ours, -1.0))
    assert (wall_rows.amax(1) > -0.5).all(), wall_rows.amax(1).min()
    assert (ours[~near] < -0.999).all()
    # The original's sampling of the unfiltered 2 cm map misses it at some offset.
    raw = local_maps(unfiltered, states)[0, :, 0]
    raw_rows = torch.where(near[:, :, None], raw, torch.full_like(raw, -1.0))
    assert (raw_rows.amax(1).amax(1) < -0.9).any()


@pytest.mark.parametrize(
    "theta, wall, expect",
    [
        (0.0, (6.0, 2.0, 6.1, 8.0), "ahead"),  # facing +x, wall 1 m ahead
        (math.pi / 2, (2.0, 6.0, 8.0, 6.1), "ahead"),  # facing +y
        (math.pi, (3.9, 2.0, 4.0, 8.0), "ahead"),  # facing -x
        (-math.pi / 2, (2.0, 3.9, 8.0, 4.0), "ahead"),  # facing -y
        (0.0, (5.5, 5.5, 7.0, 5.6), "left"),  # facing +x, 0.5-2 m ahead, 0.5 m to the left
        (0.0, (5.5, 4.4, 7.0, 4.5), "right"),
    ],
)
def test_orientation_convention(theta, wall, expect):
    """Row 0 is furthest ahead, the particle at the bottom middle; column 0 is the left."""
    m = one_map(500, 500, [wall])
    lm = local_maps(prepared(m), torch.tensor([[[5.0, 5.0, theta]]]))[0, 0, 0]
    hot = (lm > -0.5).nonzero()
    rows, cols = hot[:, 0], hot[:, 1]
    if expect == "ahead":
        # 1.0-1.1 m ahead: row i covers [(27 - i), (28 - i)) * 16 cm -> row 21 = [0.96, 1.12).
        assert set(rows.tolist()) == {21}
        assert cols.min() == 0 and cols.max() == S - 1
    else:
        # 0.5-0.6 m to the side: 0.56 m from the centre line -> column 13.5 -/+ 3.5.
        assert set(cols.tolist()) == ({10} if expect == "left" else {17})
        # 0.5-2.0 m ahead: rows 15 (1.92-2.08, partly) .. 24 (0.48-0.64, mostly)
        assert set(range(16, 24)) <= set(rows.tolist()) <= set(range(15, 25))


def test_padding_and_outside_read_zero_and_elements_are_independent():
    big = one_map(300, 400, [(1.0, 1.0, 7.0, 1.1)])
    small = one_map(150, 200, [(1.0, 1.0, 3.0, 1.1), (3.9, 0.0, 4.0, 3.0)])  # a wall at its edge
    batch = torch.cat([big, F.pad(small, (0, 200, 0, 150))])
    p = prepare_map(
        batch, torch.tensor([[300, 400], [150, 200]]), torch.full((2,), RES), torch.zeros(2, 2)
    )
    states = torch.tensor(
        [
            [[2.0, 3.5, 0.0], [-5.0, -5.0, 1.0]],  # element 0: inside; far outside the tensor
            [[6.0, 4.5, 0.3], [2.5, 1.5, 0.2]],  # element 1: in its padding; at its border
        ]
    )
    out = local_maps(p, states)
    assert out.shape == (2, 2, 1, S, S)
    assert (out[0, 1] == 0).all()
    assert (out[1, 0] == 0).all()  # the window (4.48 m) lies entirely in the padding
    assert (out[0, 0] < 0).all()  # a window inside the map: free space and no wall
    assert (out[1, 1] == 0).any() and (out[1, 1] > 0).any()
    # Each element's maps are those of the element alone, padded or not.
    for b, m in enumerate([big, small]):
        alone = prepare_map(m, torch.tensor([m.shape[-2:]]), torch.tensor([RES]), torch.zeros(1, 2))
        torch.testing.assert_close(out[b], local_maps(alone, states[b : b + 1])[0])


def test_mixed_resolutions_in_one_batch():
    """The same world at 2 cm and 4 cm (walls on 4 cm boundaries) gives nearly the same maps."""
    fine = one_map(400, 400, [(1.0, 1.2, 7.0, 1.32), (4.0, 0.4, 4.08, 7.6)])
    coarse = F.avg_pool2d(fine, 2)
    batch = torch.cat([fine, F.pad(coarse, (0, 200, 0, 200))])
    p = prepare_map(
        batch, torch.tensor([[400, 400], [200, 200]]), torch.tensor([0.02, 0.04]), torch.zeros(2, 2)
    )
    states = torch.tensor([[[2.5, 0.5, 1.2], [5.7, 6.9, -2.0]]]).expand(2, 2, 3)
    out = local_maps(p, states)
    assert (out[0] > 0).any()
    # Equal box means on both grids; bilinear interpolation over 2 vs 4 cm differs a little
    # where the filtered profile kinks (its slope is ~1/8 per cm).
    torch.testing.assert_close(out[0], out[1], atol=0.08, rtol=0)
    assert (out[0] - out[1]).abs().mean() < 0.005


def test_one_grid_sample_per_batch_and_no_map_copy(monkeypatch):
    m = one_map(120, 130, [(1.0, 1.0, 2.0, 1.1)]).expand(3, 1, 120, 130).contiguous()
    p = prepared(m)
    calls = []
    real = F.grid_sample

    def spy(input, grid, *args, **kwargs):
        calls.append((input.data_ptr(), tuple(input.shape), tuple(grid.shape)))
        return real(input, grid, *args, **kwargs)

    monkeypatch.setattr(F, "grid_sample", spy)
    out = local_maps(p, torch.rand(3, 7, 3))
    assert out.shape == (3, 7, 1, S, S)
    assert calls == [(p.maps.data_ptr(), (3, 1, 120, 130), (3, 7 * S, S, 2))]


def test_gradients_reach_the_pose():
    m = one_map(200, 200, [(2.0, 1.0, 2.1, 3.0)])
    states = torch.tensor([[[1.2, 2.0, 0.1]]], requires_grad=True)
    local_maps(prepared(m), states).sum().backward()
    assert torch.isfinite(states.grad).all() and states.grad.abs().sum() > 0


@pytest.mark.parametrize(
    "args, message",
    [
        (dict(map=torch.zeros(1, 50, 50)), "expected map of shape"),
        (dict(map=torch.zeros(1, 1, 50, 50, dtype=torch.uint8)), "floating-point map"),
        (dict(map_size=torch.tensor([50, 50])), "expected map_size of shape"),
        (dict(map_size=torch.tensor([[60, 50]])), "map_size must be within"),
        (dict(map_size=torch.tensor([[50.0, 50.0]])), "integer map_size"),
        (dict(map_resolution=torch.tensor([0.0])), "map_resolution must be > 0"),
        (dict(map_origin=torch.zeros(2)), "expected map_origin of shape"),
    ],
)
def test_bad_map_inputs(args, message):
    inputs = dict(
        map=torch.zeros(1, 1, 50, 50),
        map_size=torch.tensor([[50, 50]]),
        map_resolution=torch.tensor([RES]),
        map_origin=torch.zeros(1, 2),
    )
    inputs.update(args)
    with pytest.raises((ValueError, TypeError), match=message):
        prepare_map(**inputs)


def test_bad_states():
    p = prepared(torch.zeros(2, 1, 50, 50))
    with pytest.raises(ValueError, match=r"expected states of shape \(B, K, 3\)"):
        local_maps(p, torch.zeros(2, 5, 2))
    with pytest.raises(ValueError, match=r"expected states of shape \(B, K, 3\)"):
        local_maps(p, torch.zeros(3, 5, 3))
