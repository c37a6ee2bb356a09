"""Draw one `/scene` message of a log top-down, from its decoded protobuf primitives.

    python docs/foxglove/render_scene.py RUN.mcap --t 6 --out docs/foxglove/scene.png

Not a Foxglove screenshot (the app needs the internet here): the SceneUpdate recorded at the
first scene step at or after `--t` s, decoded with mcap-protobuf-support from the schema in
the file, each cube, cylinder, arrow, line and text drawn where the message puts it (z is
dropped), so the picture shows what the log gives Foxglove's 3D panel.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

from matplotlib.figure import Figure
from matplotlib.patches import Circle, FancyArrow, Polygon
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory


def scene_at(path: Path, t: float) -> tuple[float, Any]:
    """(time [s], the decoded foxglove.SceneUpdate) of the first scene at or after t."""
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, _, message, scene in reader.iter_decoded_messages(topics=["/scene"]):
            if message.log_time >= t * 1e9:
                return message.log_time * 1e-9, scene
    raise SystemExit(f"{path}: no /scene message at or after {t} s")


def rgba(c: Any) -> tuple[float, float, float, float]:
    return (c.r, c.g, c.b, c.a)


def yaw(q: Any) -> float:
    return 2 * math.atan2(q.z, q.w)


def box(pose: Any, sx: float, sy: float) -> list[tuple[float, float]]:
    c, s = math.cos(yaw(pose.orientation)), math.sin(yaw(pose.orientation))
    x, y = pose.position.x, pose.position.y
    return [
        (x + c * dx - s * dy, y + s * dx + c * dy)
        for dx, dy in ((sx, sy), (sx, -sy), (-sx, -sy), (-sx, sy))
    ]


def render(path: Path, t: float, out: Path) -> Path:
    when, scene = scene_at(path, t)
    fig = Figure(figsize=(7, 5.4), dpi=110)
    ax = fig.add_axes((0.08, 0.08, 0.9, 0.86))
    robots = []
    for entity in scene.entities:
        for line in entity.lines:
            ax.plot([p.x for p in line.points], [p.y for p in line.points], color=rgba(line.color))
        for cylinder in entity.cylinders:
            where = cylinder.pose.position
            ax.add_patch(
                Circle((where.x, where.y), cylinder.size.x / 2, color=rgba(cylinder.color))
            )
        for cube in entity.cubes:
            corners = box(cube.pose, cube.size.x / 2, cube.size.y / 2)
            ax.add_patch(Polygon(corners, color=rgba(cube.color), zorder=3))
        for arrow in entity.arrows:
            theta, p = yaw(arrow.pose.orientation), arrow.pose.position
            length = arrow.shaft_length + arrow.head_length
            ax.add_patch(
                FancyArrow(
                    p.x, p.y, length * math.cos(theta), length * math.sin(theta),
                    width=arrow.shaft_diameter, head_width=arrow.head_diameter,
                    head_length=arrow.head_length, length_includes_head=True,
                    color=rgba(arrow.color), zorder=4 if entity.id != "links" else 2,
                )
            )  # fmt: skip
        for sphere in entity.spheres:
            p = sphere.pose.position
            ax.add_patch(Circle((p.x, p.y), sphere.size.x / 2, color=rgba(sphere.color), zorder=5))
        for text in entity.texts:
            p = text.pose.position
            ax.text(p.x + 0.02, p.y + 0.02, text.text, color=rgba(text.color), zorder=6)
        if entity.id.startswith("robot/"):
            robots.append(entity.cubes[0].pose.position)
    cx = sum(p.x for p in robots) / len(robots)
    cy = sum(p.y for p in robots) / len(robots)
    ax.set_xlim(cx - 0.45, cx + 0.45)
    ax.set_ylim(cy - 0.35, cy + 0.35)
    ax.set_aspect("equal")
    ax.grid(True, alpha=0.3)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(
        f"{path.parent.name}/{path.name}: /scene at t = {when:.2f} s "
        f"({len(scene.entities)} entities; drawn from the decoded message)",
        fontsize=9,
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run", type=Path)
    parser.add_argument("--t", type=float, default=6.0, help="sim time [s] (default 6)")
    parser.add_argument("--out", type=Path, default=Path("scene.png"))
    args = parser.parse_args()
    print(f"wrote {render(args.run, args.t, args.out)}")


if __name__ == "__main__":
    main()
