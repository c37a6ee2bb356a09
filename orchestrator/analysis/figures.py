"""Figures of runs: one run laid out like the paper's Fig. 3, and overlays of several runs.

Uses matplotlib's object API (Figure, no pyplot), so it renders PNGs headless with the Agg
canvas and never touches the global backend.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from controllers.comm.links import DELIVERED
from controllers.neighbours import LOST_NEIGHBOUR

from .metrics import NETWORK_PREFIX, RunSignals, run_signals
from .reader import RunLog

SNAPSHOTS = 5
DPI = 120
MAX_POINTS = 2000  # per drawn line: about two per pixel column of a panel


def envelope(t: np.ndarray, y: np.ndarray, max_points: int = MAX_POINTS) -> tuple[np.ndarray, ...]:
    """(t, y) thinned to about `max_points` points that draw the same line: the minimum and
    the maximum of each of max_points/2 buckets, in time order, so peaks and the band of a
    chattering signal survive.  Short series are returned as they are."""
    n, buckets = len(t), max_points // 2
    if n <= max_points:
        return t, y
    size = -(-n // buckets)
    padded = np.concatenate([y, np.repeat(y[-1], size * buckets - n)]).reshape(buckets, size)
    base = np.arange(buckets) * size
    lo = np.minimum(base + padded.argmin(axis=1), n - 1)
    hi = np.minimum(base + padded.argmax(axis=1), n - 1)
    idx = np.stack([np.minimum(lo, hi), np.maximum(lo, hi)], axis=1).ravel()
    return t[idx], y[idx]


def thinned_path(
    x: np.ndarray, y: np.ndarray, max_points: int = MAX_POINTS
) -> tuple[np.ndarray, ...]:
    """A smooth path (x(t), y(t)) with at most about `max_points` points, ends kept."""
    step = max(1, len(x) // max_points)
    idx = np.r_[np.arange(0, len(x), step), len(x) - 1]
    return x[idx], y[idx]


def polygon_order(offsets: np.ndarray) -> list[int]:
    """Agent indices sorted by angle around the centroid of the desired offsets: the order in
    which the dashed lines join the agents into the formation polygon (closed)."""
    rel = offsets - offsets.mean(axis=0)
    order = list(np.argsort(np.arctan2(rel[:, 1], rel[:, 0]), kind="stable"))
    return [int(i) for i in order]


def plot_run(log: RunLog, out_dir: str | Path) -> list[Path]:
    """Write fig_run.png: (a) paths with the formation at SNAPSHOTS instants (triangles at the
    start, circles at the instants, dashed polygon), (b)–(e) e_px, e_py, e_vx, e_vy and
    (f)–(g) u_x, u_y of every follower. Returns the written paths."""
    sig = run_signals(log)
    fig = Figure(figsize=(11, 14))
    # fixed margins: a constrained layout measures every text twice, half the figure's time
    grid = fig.add_gridspec(
        4, 2, height_ratios=[2.2, 1, 1, 1], left=0.07, right=0.98, bottom=0.04, top=0.95,
        hspace=0.42, wspace=0.2,
    )  # fmt: skip
    _plot_paths(fig.add_subplot(grid[0, :]), sig, log)
    panels = [
        ("(b) $e_{px}$ [m]", sig.e_p[..., 0]),
        ("(c) $e_{py}$ [m]", sig.e_p[..., 1]),
        ("(d) $e_{vx}$ [m/s]", sig.e_v[..., 0]),
        ("(e) $e_{vy}$ [m/s]", sig.e_v[..., 1]),
        ("(f) $u_x$ [m/s²]", sig.u[..., 0]),
        ("(g) $u_y$ [m/s²]", sig.u[..., 1]),
    ]
    for n, (title, series) in enumerate(panels):
        ax = fig.add_subplot(grid[1 + n // 2, n % 2])
        for row, agent in enumerate(sig.followers):
            ax.plot(
                *envelope(sig.t, series[row]),
                lw=0.8,
                color=_color(sig, agent),
                label=f"follower {agent}",
            )
        _decorate(ax, title)
    where = f"{log.path.parent.name}/{log.path.name}"
    fig.suptitle(f"{log.scenario.get('name', '')}: {log.method} ({where})")
    return [_save(fig, Path(out_dir) / "fig_run.png"), *plot_network(log, out_dir)]


def plot_network(log: RunLog, out_dir: str | Path) -> list[Path]:
    """Of an impaired run (its /network topics), write fig_network.png: per link j→i the
    age of j's share that i used [steps] over time, and below it the steps at which i did
    without j (none usable, or older than max_age) and at which the link lost the share sent."""
    links = sorted(t for t in log.topics if t.startswith(NETWORK_PREFIX))
    if not links:
        return []
    fig = Figure(figsize=(11, 2.2 + 1.6 * len(links)))
    grid = fig.add_gridspec(len(links), 1, left=0.08, right=0.98, bottom=0.06, top=0.93, hspace=0.6)
    for n, topic in enumerate(links):
        ax = fig.add_subplot(grid[n, 0])
        t, age = log.field(topic, "t"), log.field(topic, "age").astype(float)
        used = np.where(age >= 0, age, np.nan)
        ax.plot(*envelope(t, np.nan_to_num(used, nan=0.0)), lw=0.8, color="C0", label="age used")
        without = age == LOST_NEIGHBOUR
        lost = log.field(topic, "fate") != DELIVERED
        top = max(float(np.nanmax(used)) if (age >= 0).any() else 1.0, 1.0)
        for where, color, alpha, label in (
            (lost, "C1", 0.15, "share lost"),
            (without, "C3", 0.35, "done without"),
        ):
            ax.fill_between(t, 0, top, where=where, color=color, alpha=alpha, lw=0, label=label)
        link = topic[len(NETWORK_PREFIX) :].replace("_to_", " → ")
        ax.set_ylabel("steps")
        _decorate(ax, f"link {link}")
    fig.suptitle(f"{log.scenario.get('name', '')}: the links ({log.path.name})")
    return [_save(fig, Path(out_dir) / "fig_network.png")]


def plot_comparison(logs: dict[str, RunLog], out_dir: str | Path) -> list[Path]:
    """Write fig_comparison.png: per follower (rows) the slot error norm, u_x and u_y (columns)
    of every run (one colour per label). Returns the written paths."""
    signals = {label: run_signals(log) for label, log in logs.items()}
    followers = list(dict.fromkeys(i for s in signals.values() for i in s.followers))
    height = 3.2 * len(followers)
    fig = Figure(figsize=(14, height))
    margins = {"left": 0.06, "right": 0.99, "bottom": 0.5 / height, "top": 1 - 0.35 / height}
    axes = fig.subplots(
        len(followers), 3, squeeze=False, gridspec_kw={**margins, "hspace": 0.55, "wspace": 0.2}
    )
    columns = ["slot error ‖·‖ [m]", "$u_x$ [m/s²]", "$u_y$ [m/s²]"]
    for row, agent in enumerate(followers):
        for n, (label, sig) in enumerate(signals.items()):
            if agent not in sig.followers:
                continue
            f = sig.followers.index(agent)
            color = f"C{n}"
            axes[row, 0].semilogy(*envelope(sig.t, sig.slot[f]), lw=0.8, color=color, label=label)
            axes[row, 1].plot(*envelope(sig.t, sig.u[f, :, 0]), lw=0.6, color=color, label=label)
            axes[row, 2].plot(*envelope(sig.t, sig.u[f, :, 1]), lw=0.6, color=color, label=label)
        for col, title in enumerate(columns):
            _decorate(axes[row, col], f"follower {agent}: {title}")
    return [_save(fig, Path(out_dir) / "fig_comparison.png")]


def _plot_paths(ax: Axes, sig: RunSignals, log: RunLog) -> None:
    """Panel (a): head paths, formation polygons at SNAPSHOTS instants."""
    snaps = np.unique(np.linspace(0, len(sig.t) - 1, SNAPSHOTS).round().astype(int))
    ring = polygon_order(log.offsets)
    ring.append(ring[0])
    for n in snaps:
        ax.plot(sig.pos[ring, n, 0], sig.pos[ring, n, 1], "--", color="0.5", lw=0.8)
    for row, agent in enumerate(sig.agents):
        color = _color(sig, agent)
        role = "leader" if agent == log.leader else "follower"
        path = thinned_path(sig.pos[row, :, 0], sig.pos[row, :, 1])
        ax.plot(*path, color=color, lw=1, label=f"{role} {agent}")
        ax.plot(sig.pos[row, 0, 0], sig.pos[row, 0, 1], "^", color=color, ms=8)
        ax.plot(sig.pos[row, snaps[1:], 0], sig.pos[row, snaps[1:], 1], "o", color=color, ms=6)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    times = ", ".join(f"{sig.t[n]:.3g}" for n in snaps)
    _decorate(ax, f"(a) formation maneuver (▲ start, ● t = {times} s)")


def _color(sig: RunSignals, agent: int) -> str:
    """One colour per agent, by its scenario index."""
    return f"C{sig.agents.index(agent)}"


def _decorate(ax: Axes, title: str) -> None:
    """Title, grid, legend, and time label for time plots."""
    ax.set_title(title, fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="upper right")
    if not ax.get_xlabel():
        ax.set_xlabel("t [s]")


def _save(fig: Figure, path: Path) -> Path:
    """Save `fig` to `path`, creating its directory."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI)
    return path
