"""Pictures of sample houses: the map (structure shaded, fixtures and furniture outlined) and
camera views.

    python scripts/house_pictures.py --seeds 3 11 27 --out docs/houses

Writes ``house-SEED.png`` per seed: left the plan as the map shows it (walls
black, the structure the map draws dark grey, doors orange) with the fixtures (green
outlines) and the furniture (blue), neither on the map, and the camera poses; right
four camera views rendered at 168 x 168 (the datasets use 56 x 56) from free poses of
the house.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402

from pfnets.viz import save_figure  # noqa: E402
from pfnets.world.floorplan import generate_house  # noqa: E402
from pfnets.world.house_maps import FreeSpace, rasterize  # noqa: E402
from pfnets.world.plan import FIXTURE_KINDS, STRUCTURE_KINDS  # noqa: E402
from pfnets.world.scene import HouseScene  # noqa: E402
from pfnets.world.sensors import SensorConfig, Sensors  # noqa: E402


def house_picture(seed: int, out: Path, views: int = 4) -> Path:
    """Draw house ``seed`` (see the module docstring) to ``out/house-SEED.png``."""
    plan = generate_house(seed)
    m = rasterize(plan)
    free = FreeSpace.from_plan(plan)
    rng = np.random.default_rng(seed)
    # Views from the centres of the largest rooms, looking at random headings.
    rooms = sorted(plan.rooms, key=lambda r: -r.rect.area)[:views]
    poses = []
    for room in rooms:
        xy = free.sample(rng, 1, room.id)[0]
        poses.append((xy[0], xy[1], rng.uniform(-np.pi, np.pi)))
    fig = plt.figure(figsize=(13, 6.5))
    ax = fig.add_axes((0.0, 0.02, 0.5, 0.9))
    built = np.zeros(m.shape, bool)
    for w in plan.built_ins(STRUCTURE_KINDS):  # on the map: grey over the walls' black
        sl = (slice(int((w.rect.y0 - m.origin[1]) / m.resolution + 0.5),
                    int((w.rect.y1 - m.origin[1]) / m.resolution + 0.5)),
              slice(int((w.rect.x0 - m.origin[0]) / m.resolution + 0.5),
                    int((w.rect.x1 - m.origin[0]) / m.resolution + 0.5)))  # fmt: skip
        built[sl] = True
    image = np.ones((*m.shape, 3))
    image[m.walls > 0] = 0.0
    image[built] = 0.45
    image[m.doors > 0] = (1.0, 0.6, 0.2)
    ax.imshow(image, origin="lower", extent=m.extent)
    # Off the map, outlined: the fixtures (green) and the furniture (blue).
    outlines = [(w.rect, "tab:green") for w in plan.built_ins(FIXTURE_KINDS)]
    outlines += [(f.footprint, "tab:blue") for f in plan.furniture]
    for r, colour in outlines:
        ax.add_patch(Rectangle((r.x0, r.y0), r.width, r.height, fill=False, ec=colour, lw=0.7))
    for k, (x, y, th) in enumerate(poses):
        ax.arrow(x, y, 0.8 * np.cos(th), 0.8 * np.sin(th), width=0.08, color="tab:red")
        ax.text(x, y, f" {k + 1}", color="tab:red", fontsize=11, weight="bold")
    for room in plan.rooms:
        cx, cy = room.rect.center
        ax.text(cx, cy, room.category.replace("_", " "), ha="center", va="center", fontsize=7,
                color="0.35")  # fmt: skip
    ax.set_title(f"house {seed}: {plan.building_area:.0f} m^2, {len(plan.rooms)} rooms, "
                 f"{len(plan.built_ins(FIXTURE_KINDS))} fixtures, {len(plan.furniture)} pieces "
                 "of furniture",
                 fontsize=10)  # fmt: skip
    ax.set_axis_off()
    config = SensorConfig(image_size=168, render_size=168)
    with HouseScene(plan) as scene:
        sensors = Sensors(scene, config)
        for k, pose in enumerate(poses):
            rgb, _ = sensors.camera(np.array(pose))
            row, col = divmod(k, 2)
            axv = fig.add_axes((0.53 + 0.235 * col, 0.5 - 0.47 * row, 0.22, 0.42))
            axv.imshow(rgb)
            axv.set_title(f"view {k + 1}")
            axv.set_axis_off()
    return save_figure(fig, out / f"house-{seed}.png", dpi=90)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[3, 11, 27])
    parser.add_argument("--out", type=Path, default=Path("docs/houses"))
    args = parser.parse_args()
    for seed in args.seeds:
        print(house_picture(seed, args.out))


if __name__ == "__main__":
    main()
