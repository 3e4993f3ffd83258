"""A still figure of one episode, in the style of the paper's Fig. 2.

:func:`record_episode` runs one episode (any ``render_mode``, none needed) and keeps every
agent's position at every step in an :class:`EpisodeRecord`; :func:`plot_trajectory` draws
it with matplotlib: start positions (hollow circles), each path as dots shaded from light
(old) to dark (new), goals, obstacles and walls, and the final positions (filled, numbered).

matplotlib is imported inside :func:`plot_trajectory` and uses its Agg canvas directly (no
pyplot, no change to the global backend), so it works on servers and inside notebooks alike.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .rendering import AGENT_COLORS, Camera, agent_color

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from .env import FairNavEnv

__all__ = ["EpisodeRecord", "TrajectoryRecorder", "plot_trajectory", "record_episode"]


@dataclass
class EpisodeRecord:
    """Everything the trajectory figure needs from one episode (world units).

    ``positions`` (T+1, N, 2) and ``finished`` (T+1, N): after reset and after each step;
    ``obstacles`` (T+1, O, 2) (they may move); ``targets`` (G, 2) goals or expected positions;
    ``landmarks`` (L, 2); walls as ``wall_starts``/``wall_ends`` (W, 2), ``wall_thickness``
    (W,); ``view`` (x0, y0, x1, y1): the world box the video camera shows; ``metrics``:
    ``env.episode_metrics()`` at the last step; ``path_length`` (N,): the env's own count of
    the distance travelled (physics substeps included, so a little more than the polyline
    through the recorded positions). ``obstacle_radius``: the radius of every obstacle, or a
    list of one radius per obstacle when obstacle groups differ in size; ``agent_radius``
    likewise, a list of one radius per agent with agent groups.
    """

    scenario: str
    variant: str
    half_size: float
    agent_radius: float | list[float]
    obstacle_radius: float | list[float]
    goal_threshold: float
    is_formation: bool
    targets: np.ndarray
    landmarks: np.ndarray
    wall_starts: np.ndarray
    wall_ends: np.ndarray
    wall_thickness: np.ndarray
    positions: np.ndarray
    finished: np.ndarray
    obstacles: np.ndarray
    view: tuple[float, float, float, float] = (-1.25, -1.25, 1.25, 1.25)
    metrics: dict[str, float] = field(default_factory=dict)
    path_length: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def steps(self) -> int:
        return len(self.positions) - 1


class TrajectoryRecorder:
    """Collects an :class:`EpisodeRecord` step by step: ``start(env)`` after reset, then
    ``record(env)`` after every step, then ``result(env)``."""

    def start(self, env: Any) -> None:
        base = env.unwrapped if hasattr(env, "unwrapped") else env
        self._base: FairNavEnv = base
        self._pos = [base.world.agent_pos.copy()]
        self._fin = [base.finished.copy()]
        self._obs = [base.world.obstacle_pos.copy()]

    def record(self, env: Any) -> None:
        b = self._base
        self._pos.append(b.world.agent_pos.copy())
        self._fin.append(b.finished.copy())
        self._obs.append(b.world.obstacle_pos.copy())

    def result(self) -> EpisodeRecord:
        b = self._base
        sc, w = b.scenario, b.world
        cam = Camera.from_config(sc.render, sc.half_size)
        return EpisodeRecord(
            scenario=sc.name,
            variant=sc.reward.variant_name,
            half_size=sc.half_size,
            agent_radius=(sc.agents.radius if sc.agents.groups is None
                          else w.agent_radii.tolist()),
            obstacle_radius=(sc.obstacle_groups[0].radius if len(sc.obstacle_groups) == 1
                             else w.obstacle_radius.tolist()),
            goal_threshold=sc.goals.threshold,
            is_formation=bool(b.is_formation),
            targets=np.array(b.targets, dtype=np.float64).reshape(-1, 2),
            landmarks=np.array(b.landmarks, dtype=np.float64).reshape(-1, 2),
            wall_starts=np.array(w.wall_starts, dtype=np.float64).reshape(-1, 2),
            wall_ends=np.array(w.wall_ends, dtype=np.float64).reshape(-1, 2),
            wall_thickness=np.array(w.wall_thickness, dtype=np.float64).reshape(-1),
            positions=np.stack(self._pos),
            finished=np.stack(self._fin),
            obstacles=np.stack(self._obs),
            view=(cam.x0, cam.y0, cam.x1, cam.y1),
            metrics=dict(b.episode_metrics()),
            path_length=np.array(b.path_length, dtype=np.float64),
        )


def record_episode(
    env: Any,
    policy: Callable[[dict[str, Any]], dict[str, Any]] | None = None,
    seed: int | None = None,
    max_steps: int | None = None,
) -> EpisodeRecord:
    """Run one episode of a ParallelEnv (any render mode) and record it.

    ``policy`` maps the live agents' observations to actions (None: random legal actions
    seeded by ``seed``); ``seed`` seeds ``reset``; ``max_steps`` stops early.
    """
    from .video import random_policy

    if policy is None:
        policy = random_policy(env, seed)
    rec = TrajectoryRecorder()
    obs, _ = env.reset(seed=seed)
    if hasattr(policy, "begin_episodes"):  # a stateful policy (FEN) starts afresh
        policy.begin_episodes(1, len(env.agents))
    rec.start(env)
    step = 0
    while env.agents and (max_steps is None or step < max_steps):
        # Only live agents act (remove_finished drops agents that are still in obs).
        obs, *_ = env.step(policy({a: obs[a] for a in env.agents}))
        step += 1
        rec.record(env)
    return rec.result()


def _rgb(c: tuple[int, int, int]) -> tuple[float, float, float]:
    return (c[0] / 255.0, c[1] / 255.0, c[2] / 255.0)


def plot_trajectory(
    record: EpisodeRecord,
    path: str | os.PathLike | None = None,
    *,
    size_in: float = 5.0,
    dpi: int = 160,
    view: tuple[float, float, float, float] | None = None,
    title: str | None = None,
    legend: bool = True,
) -> Figure:
    """Draw one recorded episode; save it to ``path`` (PNG, PDF, SVG by suffix) if given.

    Parameters
    ----------
    record : from :func:`record_episode` (or :class:`TrajectoryRecorder`).
    size_in, dpi : figure side in inches and resolution of raster output.
    view : world box (x0, y0, x1, y1) shown; default the video camera's (``record.view``:
        the scenario's ``render.view``, or the arena plus ``render.margin``), fixed whatever
        the paths, so that figures of several policies on one layout line up.
    title : default: scenario, variant and the episode's F, S and D.
    legend : a legend of the markers (start, path, final, goal, obstacle).

    Returns the matplotlib Figure (Agg canvas attached).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
    from matplotlib.patches import Circle, Polygon, Rectangle

    fig = Figure(figsize=(size_in, size_in + (0.45 if legend else 0.0)), dpi=dpi)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    h = record.half_size
    x0, y0, x1, y1 = record.view if view is None else view
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.add_patch(Rectangle((-h, -h), 2 * h, 2 * h, fill=False, ec="#b4bbc4", lw=0.8, zorder=0))
    ax.set_xticks(np.linspace(-h, h, 5))
    ax.set_yticks(np.linspace(-h, h, 5))
    ax.tick_params(labelsize=7, length=2, color="#9aa3ad", labelcolor="#5b6470")
    ax.set_axisbelow(True)  # grid under walls and goals, not across them
    ax.grid(True, color="#eceff3", lw=0.6)
    for s in ax.spines.values():
        s.set_visible(False)

    n_agents = record.positions.shape[1]
    agent_radii = np.broadcast_to(np.asarray(record.agent_radius, dtype=np.float64),
                                  (n_agents,))
    r = float(agent_radii.max()) if n_agents else 0.0  # goal rings fit the largest agent
    # Walls (true thickness) and obstacles (final positions; moving ones leave a faint path).
    for a, b, t in zip(record.wall_starts, record.wall_ends, record.wall_thickness, strict=True):
        d = b - a
        n = np.array([-d[1], d[0]]) / (np.linalg.norm(d) + 1e-12) * (t / 2.0)
        ax.add_patch(Polygon([a + n, b + n, b - n, a - n], closed=True, fc="#606a78",
                             ec="none", zorder=1))
    if record.obstacles.shape[1]:
        moved = np.abs(record.obstacles[-1] - record.obstacles[0]).max() > 1e-9
        radii = np.broadcast_to(np.asarray(record.obstacle_radius, dtype=np.float64),
                                record.obstacles.shape[1:2])
        for k in range(record.obstacles.shape[1]):
            if moved:
                ax.plot(record.obstacles[:, k, 0], record.obstacles[:, k, 1], color="#4a4f57",
                        lw=0.6, alpha=0.35, zorder=1)
            x, y = record.obstacles[-1, k]
            ax.add_patch(Circle((x, y), float(radii[k]), fc="#4a4f57", ec="none", zorder=2))

    # Goals a little wider than an agent, as in the video: an agent on its goal sits inside.
    g_r = 1.3 * r
    for x, y in record.targets:
        ax.add_patch(Circle((x, y), g_r, fc="#e3f0ef", ec="#406e6e", lw=1.0, zorder=2))
    for x, y in record.landmarks:
        ax.plot([x], [y], marker="D", ms=6, color="#37285a", zorder=6)

    # Paths: one dot per step, light (old) to dark (new), as in the paper's Fig. 2.
    pos = record.positions
    t_n, n = pos.shape[0], pos.shape[1]
    shade = np.linspace(0.12, 1.0, t_n)
    for i in range(n):
        col = np.array(_rgb(agent_color(i)))
        ax.plot(pos[:, i, 0], pos[:, i, 1], color=col, lw=0.8, alpha=0.45, zorder=3)
        rgba = np.empty((t_n, 4))
        rgba[:, :3] = 1.0 - shade[:, None] * (1.0 - col[None, :])  # mixed with white
        rgba[:, 3] = 1.0
        ax.scatter(pos[1:-1, i, 0], pos[1:-1, i, 1], s=9, c=rgba[1:-1], lw=0, zorder=4)
        # Start: hollow circle at true size; end: filled and numbered.
        r_i = float(agent_radii[i])
        ax.add_patch(Circle(tuple(pos[0, i]), r_i, fc="white", ec=col, lw=1.2, ls="-",
                            zorder=5))
        done = bool(record.finished[-1, i])
        ax.add_patch(Circle(tuple(pos[-1, i]), r_i, fc=col, ec=col * 0.62,
                            lw=1.8 if done else 0.8, zorder=7))
        lum = 0.299 * col[0] + 0.587 * col[1] + 0.114 * col[2]
        ax.text(pos[-1, i, 0], pos[-1, i, 1], str(i), ha="center", va="center",
                fontsize=6.5, fontweight="bold", color="white" if lum < 0.59 else "#1e1e1e",
                zorder=8)

    m = record.metrics
    if title is None:
        parts = [f"{record.scenario} ({record.variant})", f"{record.steps} steps"]
        if "fairness" in m:
            parts.append(f"F = {m['fairness']:.2f}")
        if "success_rate" in m:
            parts.append(f"S = {100 * m['success_rate']:.0f}%")
        if "total_distance" in m:
            parts.append(f"D = {m['total_distance']:.2f}")
        title = ",  ".join(parts)
    ax.set_title(title, fontsize=8.5, color="#2d323a")
    if legend:
        c0 = _rgb(AGENT_COLORS[0])
        handles = [
            Line2D([], [], ls="", marker="o", mfc="white", mec=c0, ms=6, label="start"),
            Line2D([], [], ls="-", lw=0.8, color=c0, marker="o", ms=3, mfc=c0, mec="none",
                   alpha=0.6, label="path (light = old)"),
            Line2D([], [], ls="", marker="o", mfc=c0, mec=c0, ms=6, label="final"),
            Line2D([], [], ls="", marker="o", mfc="#e3f0ef", mec="#406e6e", ms=8,
                   label="formation slot" if record.is_formation else "goal"),
        ]
        if len(record.landmarks):
            handles.append(Line2D([], [], ls="", marker="D", color="#37285a", ms=5,
                                  label="landmark"))
        if record.obstacles.shape[1]:
            handles.append(Line2D([], [], ls="", marker="o", color="#4a4f57", ms=5,
                                  label="obstacle"))
        fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=6.5,
                   frameon=False, handletextpad=0.3, columnspacing=1.0)
        fig.subplots_adjust(left=0.08, right=0.98, top=0.94, bottom=0.09)
    else:
        fig.subplots_adjust(left=0.08, right=0.98, top=0.94, bottom=0.05)
    if path is not None:
        out = Path(path)
        out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out, dpi=dpi, facecolor="white")
    return fig
