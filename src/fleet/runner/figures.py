"""Paper-style figures, rendered headless (Agg): trajectories (Fig. 9/11/13), speeds (Fig. 10)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.patches import Circle, Polygon

from fleet.control.models import get_model
from fleet.palette import robot_style

if TYPE_CHECKING:
    from fleet.runner.report import RunRecorder

__all__ = ["plot_speeds", "plot_trajectory"]


def _rect(
    cx: float, cy: float, length: float, width: float, yaw: float
) -> list[tuple[float, float]]:
    c, s = math.cos(yaw), math.sin(yaw)
    pts = [
        (0.5 * length, 0.5 * width),
        (-0.5 * length, 0.5 * width),
        (-0.5 * length, -0.5 * width),
        (0.5 * length, -0.5 * width),
    ]
    return [(cx + c * x - s * y, cy + s * x + c * y) for x, y in pts]


def _legend_columns(ids: tuple[int, ...]) -> int:
    """Two legend columns past 8 robots, so that 16 do not cover the plot."""
    return 2 if len(ids) > 8 else 1


def plot_trajectory(recorder: RunRecorder, path: Path, outline_every_s: float = 10.0) -> None:
    """Paths with O at the start, X at the goal, robot outlines every ``outline_every_s``,
    obstacles."""
    fig, ax = plt.subplots(figsize=(7, 6))
    obstacles = recorder.scenario.obstacles
    for box in obstacles.boxes:
        ax.add_patch(
            Polygon(
                _rect(*box.center_m, *box.size_m, math.radians(box.yaw_deg)),
                closed=True,
                color="0.35",
            )
        )
    for circle in obstacles.circles:
        ax.add_patch(Circle(circle.center_m, circle.radius_m, color="0.35"))
    for wall in obstacles.walls:
        ax.plot(
            [wall.start_m[0], wall.end_m[0]], [wall.start_m[1], wall.end_m[1]], color="0.2", lw=3
        )
    ids = tuple(recorder.tracks)
    for tr in recorder.tracks.values():
        style = robot_style(tr.robot_id, ids)
        colour = style.colour
        model = get_model(tr.model, defined=recorder.scenario.models)
        if tr.rows:
            xs = [r[1] for r in tr.rows]
            ys = [r[2] for r in tr.rows]
            ax.plot(
                xs,
                ys,
                color=colour,
                ls=style.line_style,
                lw=1.5,
                label=f"robot {tr.robot_id} ({tr.model})",
            )
            next_t = 0.0
            for t, x, y, th, *_ in tr.rows:
                if t + 1e-9 >= next_t:
                    ax.add_patch(
                        Polygon(
                            _rect(x, y, model.length_m, model.width_m, th),
                            closed=True,
                            fill=False,
                            ec=colour,
                            lw=0.8,
                            alpha=0.7,
                        )
                    )
                    next_t += outline_every_s
        ax.plot(*tr.start, marker="o", ms=10, mfc="none", mec=colour, mew=2)
        if tr.goal is not None:
            ax.plot(*tr.goal, marker="x", ms=10, color=colour, mew=2)
    ax.set_aspect("equal")
    ax.set_xlabel("X (m)")
    ax.set_ylabel("Y (m)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8, ncol=_legend_columns(ids))
    ax.set_title(
        f"{recorder.scenario.name} ({recorder.mode}, {recorder.consensus}): "
        f"O start, X goal, outline every {outline_every_s:g} s"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_speeds(recorder: RunRecorder, path: Path) -> None:
    """Linear and angular speed of every robot over time, like the paper's Fig. 10."""
    fig, (ax_v, ax_w) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    ids = tuple(recorder.tracks)
    for tr in recorder.tracks.values():
        style = robot_style(tr.robot_id, ids)
        ts = [r[0] for r in tr.rows]
        ax_v.plot(
            ts,
            [r[4] for r in tr.rows],
            color=style.colour,
            ls=style.line_style,
            label=f"robot {tr.robot_id}",
        )
        ax_w.plot(ts, [r[5] for r in tr.rows], color=style.colour, ls=style.line_style)
    ax_v.set_ylabel("linear speed (m/s)")
    ax_w.set_ylabel("angular speed (rad/s)")
    ax_w.set_xlabel("time (s)")
    for ax in (ax_v, ax_w):
        ax.grid(True, alpha=0.3)
    ax_v.legend(loc="best", fontsize=8, ncol=_legend_columns(ids))
    fig.suptitle(f"{recorder.scenario.name}: speeds ({recorder.mode})")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
