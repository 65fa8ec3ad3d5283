"""Figures for people: a house with its maps, furniture, a trajectory and sensor frames;
localization runs in the simulated houses and over real laser logs.

Plots use the map convention of ``docs/conventions.md``: ``origin='lower'``, x to the right,
y up, extents in metres. Every figure is written atomically (temporary file,
then rename). Figures are drawn on matplotlib's Agg canvas directly, never through
``pyplot``, so importing this module leaves the user's matplotlib backend as it was.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from pfnets.atomic import atomic_path
from pfnets.io.rosmap import OccupancyMap
from pfnets.world.plan import ROOM_CATEGORIES, FloorPlan

__all__ = [
    "new_figure",
    "save_figure",
    "show_trajectory_item",
    "plot_error_over_time",
    "plot_localization",
    "animate_localization",
    "plot_log_localization",
    "plot_learning_curve",
    "ROOM_COLORS",
]

#: One colour per room category, in :data:`ROOM_CATEGORIES` order.
ROOM_COLORS = matplotlib.colormaps["Set2"](np.arange(len(ROOM_CATEGORIES)))


def new_figure(**kwargs: Any) -> Figure:
    """A figure on its own Agg canvas (``kwargs`` go to :class:`~matplotlib.figure.Figure`),
    outside pyplot: nothing to close, and no backend is selected."""
    fig = Figure(**kwargs)
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig: Figure, path: str | Path, dpi: int = 110) -> Path:
    """Save ``fig`` to ``path`` (format from the suffix) atomically.

    A figure made through pyplot (by a caller) is closed in pyplot afterwards;
    pyplot is never imported here.
    """
    path = Path(path)
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=dpi, bbox_inches="tight")
    finally:
        pyplot = sys.modules.get("matplotlib.pyplot")
        if pyplot is not None:
            pyplot.close(fig)
    return path


def _extent(item: dict) -> tuple[float, float, float, float]:
    """The map's (left, right, bottom, top) in metres, as ``imshow``'s ``extent``."""
    h, w = item["map"].shape[-2:]
    res = float(item["map_resolution"])
    x0, y0 = (float(v) for v in item["map_origin"])
    return x0, x0 + w * res, y0, y0 + h * res


def _draw_plan(ax: Axes, plan: FloorPlan, furniture: bool = True) -> None:
    for d in plan.doors:
        r = d.rect
        ax.add_patch(Rectangle((r.x0, r.y0), r.width, r.height, color="tab:orange", lw=0))
    if furniture:
        for f in plan.furniture:
            r = f.footprint
            ax.add_patch(
                Rectangle((r.x0, r.y0), r.width, r.height, fill=False, ec="tab:blue", lw=0.8)
            )


def show_trajectory_item(item: dict, plan: FloorPlan, path: str | Path, title: str = "") -> Path:
    """Draw a dataset item (see :class:`~pfnets.data.TrajectoryDataset`) to a PNG.

    Top row: walls and doors with furniture outlines (blue, not on the map) and
    the trajectory (red, start marked); room categories; room ids. Below: the
    sensor frames present in ``item`` at four steps of the trajectory, with the
    LIDAR (dots) and LIDAR-W (line) ranges per beam.
    """
    poses = item["poses"].numpy()
    sensors = [s for s in ("rgb", "depth", "lidar") if s in item]
    steps = np.linspace(0, len(poses) - 1, 4).round().astype(int)
    rows = 1 + len(sensors)
    fig = new_figure(figsize=(14, 3.4 * rows))
    axes = fig.subplots(rows, 4, squeeze=False)
    _draw_item_maps(axes[0], item, plan, steps, title)
    for row, name in enumerate(sensors, start=1):
        for c, t in enumerate(steps):
            _draw_sensor_frame(fig, axes[row, c], item, name, t)
    for ax in axes[0, :3]:
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
    return save_figure(fig, path)


def _draw_item_maps(
    axes: np.ndarray, item: dict, plan: FloorPlan, steps: np.ndarray, title: str
) -> None:
    """The top row of :func:`show_trajectory_item` on ``axes`` (4,): the walls, doors,
    furniture and path with headings at ``steps``; the room categories; the room ids;
    a text panel."""
    walls = item["map"][0].numpy()
    extent = _extent(item)
    poses = item["poses"].numpy()
    ax = axes[0]
    ax.imshow(walls, origin="lower", extent=extent, cmap="gray_r", vmin=0, vmax=1)
    _draw_plan(ax, plan)
    ax.plot(poses[:, 0], poses[:, 1], "r-", lw=1)
    ax.plot(poses[0, 0], poses[0, 1], "ro", ms=4)
    for t in steps:
        x, y, th = poses[t]
        ax.arrow(x, y, 0.4 * np.cos(th), 0.4 * np.sin(th), color="r", width=0.03)
    ax.set_title("walls, doors (orange), furniture (blue), path")

    ax = axes[1]
    for room in plan.rooms:
        c = ROOM_CATEGORIES.index(room.category)
        r = room.rect
        ax.add_patch(Rectangle((r.x0, r.y0), r.width, r.height, color=ROOM_COLORS[c], lw=0))
        ax.text(*r.center, room.category.replace("_", "\n"), ha="center", va="center", fontsize=6)
    ax.imshow(np.ma.masked_equal(walls, 0), origin="lower", extent=extent, cmap="gray_r")
    ax.set_title("room categories")

    ax = axes[2]
    if "room_ids" in item:
        ids = item["room_ids"].numpy().astype(float)
        ax.imshow(np.ma.masked_less(ids, 0), origin="lower", extent=extent, cmap="tab20")
    for room in plan.rooms:
        ax.text(*room.rect.center, str(room.id), ha="center", va="center", fontsize=7)
    ax.set_xlim(extent[:2])
    ax.set_ylim(extent[2:])
    ax.set_title("room ids")

    ax = axes[3]
    ax.axis("off")
    text = [
        title,
        f"{len(plan.rooms)} rooms, {plan.building_area:.0f} m^2",
        f"{len(plan.furniture)} pieces of furniture",
        f"{len(poses)} steps",
    ]
    ax.text(0, 0.9, "\n".join(t for t in text if t), va="top", fontsize=10)


def _draw_sensor_frame(fig: Figure, ax: Axes, item: dict, name: str, t: int) -> None:
    """Sensor ``name``'s frame at step ``t`` of ``item`` on ``ax``: an image (rgb, depth
    in metres with its colour bar on ``fig``) or the ranges (m) per beam (lidar)."""
    if name == "rgb":
        ax.imshow(item["rgb"][t].permute(1, 2, 0).numpy())
        ax.set_title(f"rgb, step {t}")
    elif name == "depth":
        im = ax.imshow(item["depth"][t, 0].numpy(), cmap="viridis")
        fig.colorbar(im, ax=ax, fraction=0.046, label="m")
        ax.set_title(f"depth, step {t}")
    else:
        ax.plot(item["lidar"][t].numpy(), "k.", ms=3, label="lidar")
        if "lidar_w" in item:
            ax.plot(item["lidar_w"][t].numpy(), "g-", lw=1, label="lidar-w")
        ax.set_xlabel("beam (left to right)")
        ax.set_ylabel("range (m)")
        ax.legend(fontsize=7)
        ax.set_title(f"lidar, step {t}")
    if name != "lidar":
        ax.set_xticks([])
        ax.set_yticks([])


def plot_error_over_time(metrics: dict, path: str | Path) -> Path:
    """Mean position error per step of PF-net and Odometry-NF (``metrics`` of ``evaluate``)."""
    fig = new_figure(figsize=(6, 3.5))
    ax = fig.subplots()
    for name, m, style in (
        ("PF-net", metrics, "g-"),
        ("Odometry-NF", metrics["odometry_nf"], "k--"),
    ):
        ax.plot(np.asarray(m["error_per_step_cm"]) / 100, style, label=name)
    ax.axhline(1.0, color="r", lw=0.8, ls=":", label="1 m (success threshold)")
    ax.set_xlabel("step")
    ax.set_ylabel("mean position error (m)")
    ax.set_title(
        f"{metrics['task']}, K = {metrics['particles']}, {metrics['trajectories']} trajectories"
    )
    ax.legend()
    ax.grid(alpha=0.3)
    return save_figure(fig, path)


def _localization_axes(ax: Axes, example: dict, t: int, zoom: bool = False) -> None:
    batch = example["batch"]
    walls = batch["map"][0, 0].numpy()
    extent = _extent({k: v[0] for k, v in batch.items()})
    ax.imshow(walls, origin="lower", extent=extent, cmap="gray_r", vmin=0, vmax=1.5)
    poses = batch["poses"][0].numpy()
    est = example["estimates"].numpy()
    particles = example["particles"][t].numpy()
    weights = example.get("weights")
    if weights is None:
        ax.scatter(particles[:, 0], particles[:, 1], s=1.5, c="k", lw=0, alpha=0.6)
    else:
        w = weights[t].numpy()
        # Each point's opacity by its weight relative to the largest (equal weights: all
        # alike, as without weights); points under 1 % of it are not drawn, so a
        # histogram's near-empty cells do not hide where its mass is.
        share = w / max(float(w.max()), 1e-300)
        keep = share >= 0.01
        colors = np.zeros((int(keep.sum()), 4))
        colors[:, 3] = 0.6 * np.sqrt(share[keep])
        ax.scatter(particles[keep, 0], particles[keep, 1], s=1.5, c=colors, lw=0)
    ax.plot(poses[: t + 1, 0], poses[: t + 1, 1], "r-", lw=1.5)
    ax.plot(est[: t + 1, 0], est[: t + 1, 1], "g-", lw=1.2)
    ax.plot(*poses[t, :2], "ro", ms=4)
    ax.plot(*est[t, :2], "go", ms=4)
    ax.set_xlim(extent[:2])  # particles outside the map must not rescale the panel
    ax.set_ylim(extent[2:])
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    err = float(np.hypot(*(est[t, :2] - poses[t, :2])))
    ax.set_title(f"step {t}: error {100 * err:.0f} cm", fontsize=9)


def plot_localization(example: dict, path: str | Path, title: str = "") -> Path:
    """The paper's Figure 5: true path (red), particles (black, opacity by weight when the
    example has ``weights``), estimate (green) over time."""
    steps = len(example["estimates"])
    shown = sorted({0, min(steps - 1, 2), steps // 4, steps // 2, steps - 1})
    fig = new_figure(figsize=(3.2 * len(shown), 3.4))
    axes = fig.subplots(1, len(shown), squeeze=False)
    for ax, t in zip(axes[0], shown, strict=True):
        _localization_axes(ax, example, t)
    if title:
        fig.suptitle(title)
    return save_figure(fig, path)


def animate_localization(example: dict, path: str | Path, fps: int = 8, every: int = 1) -> Path:
    """An animated GIF of the particles, true path and estimate, one frame per step."""
    from matplotlib.animation import FuncAnimation, PillowWriter

    steps = list(range(0, len(example["estimates"]), every))
    fig = new_figure(figsize=(4.5, 4.5))
    ax = fig.subplots()

    def frame(i: int) -> None:
        ax.clear()
        _localization_axes(ax, example, steps[i])

    anim = FuncAnimation(fig, frame, frames=len(steps))
    path = Path(path)
    with atomic_path(path) as tmp:
        anim.save(tmp, writer=PillowWriter(fps=fps), dpi=80)
    return path


def plot_learning_curve(
    rows: list[dict],
    path: str | Path,
    title: str = "",
    loss_label: str = "loss (eq. 9)",
    batch_label: str = "training batch (24 trajectories, 6 BPTT segments)",
) -> Path:
    """Training loss and RMSE per batch (``log.csv`` rows of ``pfnets train``), with a
    moving average over 10 batches."""
    loss = np.array([r["loss"] for r in rows], dtype=float)
    rmse = np.array([r["rmse_cm"] for r in rows], dtype=float)
    fig = new_figure(figsize=(10, 3.5))
    axes = fig.subplots(1, 2)
    for ax, values, label in ((axes[0], loss, loss_label), (axes[1], rmse, "RMSE (cm)")):
        ax.plot(values, ".", color="0.6", ms=3, label="per batch")
        if len(values) >= 10:
            smooth = np.convolve(values, np.ones(10) / 10, mode="valid")
            ax.plot(np.arange(9, len(values)), smooth, "b-", label="mean of 10")
        ax.set_xlabel(batch_label)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.legend()
    if title:
        fig.suptitle(title)
    return save_figure(fig, path)


def plot_log_localization(
    grid: OccupancyMap,
    estimates: np.ndarray,
    odometry: np.ndarray,
    truth: np.ndarray | None,
    metrics: dict,
    path: str | Path,
) -> Path:
    """A localization run over a laser log (``pfnets localize``) to a PNG.

    Left: the map with the corrected path ``truth`` (None: the log has none), the raw
    ``odometry`` (its implausible increments, ``metrics["odometry_check"]``, marked)
    and the ``estimates``, all (N, 3) poses in metres; right: the position error of the
    estimate and of the odometry over the scans (log scale), the unscored scans before
    ``metrics["config"]["score_from"]`` shaded. ``metrics`` are the run's
    (:func:`~pfnets.robot.log_metrics.run_metrics`).
    """
    fig = new_figure(figsize=(13, 6))
    ax, err = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1.6, 1]})
    _draw_log_paths(ax, grid, estimates, odometry, truth, metrics)
    if truth is not None:
        start = int(metrics.get("config", {}).get("score_from", 0))
        _draw_log_errors(err, estimates, odometry, truth, start)
    else:
        err.axis("off")
    return save_figure(fig, path, dpi=90)


def _draw_log_paths(
    ax: Axes,
    grid: OccupancyMap,
    estimates: np.ndarray,
    odometry: np.ndarray,
    truth: np.ndarray | None,
    metrics: dict,
) -> None:
    """The map panel of :func:`plot_log_localization`."""
    shown = np.where(grid.walls, 1.0, np.where(grid.free, 0.0, 0.25))
    ax.imshow(shown, origin="lower", extent=grid.extent, cmap="gray_r", vmin=0, vmax=1)
    if truth is not None:
        ax.plot(*truth[:, :2].T, color="tab:green", lw=1.2, label="corrected (truth)")
    ax.plot(*odometry[:, :2].T, color="tab:orange", lw=0.8, label="raw odometry")
    check = metrics.get("odometry_check", {})
    flagged = [f["scan"] for f in check.get("implausible", [])]
    if flagged:
        ax.plot(*odometry[flagged, :2].T, "x", color="tab:red", ms=6,
                label=f"implausible odometry ({check['implausible_count']})")  # fmt: skip
    ax.plot(*estimates[:, :2].T, color="tab:blue", lw=0.8, ls="--", label="estimate")
    # The view: the map's known cells and the true path (raw odometry may wander far off).
    known = np.argwhere(grid.walls | grid.free)
    if len(known):
        lo = grid.origin[:2] + known.min(0)[::-1] * grid.resolution
        hi = grid.origin[:2] + (known.max(0)[::-1] + 1) * grid.resolution
        if truth is not None:
            lo = np.minimum(lo, truth[:, :2].min(0))
            hi = np.maximum(hi, truth[:, :2].max(0))
        ax.set_xlim(lo[0] - 1, hi[0] + 1)
        ax.set_ylim(lo[1] - 1, hi[1] + 1)
    m = metrics
    title = f"{Path(m['log']).name}: {m['model']}, {m['init']}, K = {m['particles']}"
    if "mean_error_m" in m:
        title += f"\nmean error {m['mean_error_m']:.3f} m, p95 {m['p95_error_m']:.3f} m"
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(loc="upper left", bbox_to_anchor=(0, -0.12), ncol=4, fontsize=8)
    ax.set_aspect("equal")


def _draw_log_errors(
    ax: Axes, estimates: np.ndarray, odometry: np.ndarray, truth: np.ndarray, score_from: int
) -> None:
    """The error panel of :func:`plot_log_localization`: where the filter strays and
    recovers, beside the raw odometry (errors floored at 1 mm for the log scale)."""
    scans = np.arange(len(estimates))
    off = np.hypot(*(estimates[:, :2] - truth[:, :2]).T)
    odo = np.hypot(*(odometry[:, :2] - truth[:, :2]).T)
    ax.semilogy(scans, np.maximum(odo, 1e-3), color="tab:orange", lw=0.8, label="raw odometry")
    ax.semilogy(scans, np.maximum(off, 1e-3), color="tab:blue", lw=0.8, label="estimate")
    if score_from:
        ax.axvspan(0, score_from, color="0.85", label="not scored")
    ax.set_xlabel("scan")
    ax.set_ylabel("position error (m)")
    ax.legend(fontsize=8)
    ax.grid(True, which="both", alpha=0.3)
