"""Off-screen rendering of a :class:`~pymunk_fair.env.FairNavEnv` with pygame-ce.

The env creates one :class:`Renderer` at the first ``render()`` call and feeds it through
``reset`` / ``after_step``; nothing here runs unless a ``render_mode`` was asked for.

Headless by design:

* pygame is imported inside this module's functions only, so ``import pymunk_fair`` and
  ``render_mode=None`` never load it (``tests/test_rendering.py`` checks this).
* ``rgb_array`` draws on plain ``pygame.Surface`` objects and never initialises the display;
  ``SDL_VIDEODRIVER``/``SDL_AUDIODRIVER`` are still set to ``dummy`` first (unless the user
  set them) so no pygame call can reach for a video or audio device behind our back.
* ``human`` initialises ``pygame.display`` only (never ``pygame.init()``, which also opens
  audio and takes seconds on some servers), and only when the first frame is drawn. With no
  display available it warns once and draws off-screen instead of crashing.

The camera is a fixed affine map from the world box ``render.view`` (default: the arena
grown by ``render.margin``) to the frame, y up, aspect kept (letterboxed): it never follows
or zooms with the agents, so frames of one video, or of two videos, line up.
"""

from __future__ import annotations

import math
import os
import sys
from collections import deque
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # imported for annotations only
    from .scenario import RenderConfig

#: What is drawn: a :class:`~pymunk_fair.env.FairNavEnv` (its world, observations, targets,
#: landmarks and metrics). Not imported: the env imports this module when it renders.
FairNavEnv = Any

__all__ = ["AGENT_COLORS", "Camera", "Renderer", "agent_color"]

#: Agent colours (matplotlib's tab10), shared with the trajectory figure so that agent k has
#: the same colour in a video and in a paper figure.
AGENT_COLORS: tuple[tuple[int, int, int], ...] = (
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (214, 39, 40),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
    (127, 127, 127),
    (188, 189, 34),
    (23, 190, 207),
)

# Palette of everything that is not an agent. Neutral greys and one muted teal for goals keep
# the ten agent colours the only saturated colours in the frame.
_MARGIN_BG = (236, 239, 243)
_ARENA_BG = (255, 255, 255)
_GRID = (229, 233, 238)
_ARENA_EDGE = (180, 187, 196)
_GOAL_RING = (64, 110, 110)
_GOAL_FILL = (150, 200, 196)
_LANDMARK = (55, 40, 90)
_OBSTACLE = (74, 79, 87)
_WALL = (96, 106, 120)
_EDGE = (170, 178, 190)
_TEXT = (45, 50, 58)

#: Channel masks of the 24-bit frame surfaces: byte 0 red, 1 green, 2 blue (little-endian).
_RGB_MASKS = (0x0000FF, 0x00FF00, 0xFF0000, 0)

# Set by us (not by the user) -> ours to undo before a human-mode display starts.
_DUMMY_SET_BY_US = False
_HUMAN_WINDOWS = 0
#: SDL video drivers that show nothing.
_HEADLESS = ("dummy", "offscreen")


def agent_color(index: int) -> tuple[int, int, int]:
    """RGB colour of agent ``index`` (tab10, cycling past ten agents)."""
    return AGENT_COLORS[index % len(AGENT_COLORS)]


def _mix(a: tuple[int, int, int], b: tuple[int, int, int], t: float) -> tuple[int, int, int]:
    """Colour a*(1-t) + b*t: fades are pre-blended with the background, which is cheaper than
    per-pixel alpha and exact on the (white) arena where trails are drawn."""
    return (
        round(a[0] + (b[0] - a[0]) * t),
        round(a[1] + (b[1] - a[1]) * t),
        round(a[2] + (b[2] - a[2]) * t),
    )


def _darker(c: tuple[int, int, int], f: float = 0.62) -> tuple[int, int, int]:
    return (round(c[0] * f), round(c[1] * f), round(c[2] * f))


def _luminance(c: tuple[int, int, int]) -> float:
    return 0.299 * c[0] + 0.587 * c[1] + 0.114 * c[2]


# ------------------------------------------------------------------------------------ camera
@dataclass(frozen=True)
class Camera:
    """Fixed world-to-pixel map: world box ``[x0, x1] x [y0, y1]`` onto a ``width x height``
    frame, y up, same scale on both axes, the box centred (letterbox bands where the aspect
    ratios differ).

    Pixel coordinates are continuous: the frame spans ``[0, width] x [0, height]`` with
    ``(0, 0)`` at the top-left corner, and a point at pixel coordinates ``(u, v)`` lies in the
    pixel ``frame[floor(v), floor(u)]``.
    """

    width: int
    height: int
    x0: float
    y0: float
    x1: float
    y1: float

    @classmethod
    def from_config(cls, render: RenderConfig, half_size: float) -> Camera:
        """The camera of a scenario's ``render`` block: ``render.view`` if set, else the
        arena ``[-h, h]^2`` grown by ``render.margin`` (a fraction of h) on every side."""
        if render.view is not None:
            (x0, y0), (x1, y1) = render.view
        else:
            e = half_size * (1.0 + render.margin)
            x0, y0, x1, y1 = -e, -e, e, e
        return cls(render.width, render.height, float(x0), float(y0), float(x1), float(y1))

    @property
    def scale(self) -> float:
        """Pixels per world unit (the same on both axes)."""
        return min(self.width / (self.x1 - self.x0), self.height / (self.y1 - self.y0))

    @property
    def offset(self) -> tuple[float, float]:
        """Pixel position of the view's top-left corner (x0, y1): the letterbox bands."""
        s = self.scale
        return (
            (self.width - (self.x1 - self.x0) * s) / 2.0,
            (self.height - (self.y1 - self.y0) * s) / 2.0,
        )

    def world_to_pixel(self, points: Any) -> np.ndarray:
        """Pixel coordinates ``(u, v)`` (float, ``(..., 2)``) of world points ``(..., 2)``."""
        p = np.asarray(points, dtype=np.float64)
        s = self.scale
        ox, oy = self.offset
        out = np.empty(p.shape, dtype=np.float64)
        out[..., 0] = ox + (p[..., 0] - self.x0) * s
        out[..., 1] = oy + (self.y1 - p[..., 1]) * s
        return out

    def pixel_index(self, point: Any) -> tuple[int, int]:
        """``(row, column)`` of the frame pixel that contains one world point."""
        u, v = self.world_to_pixel(point)
        return int(math.floor(v)), int(math.floor(u))

    def length(self, d: float) -> float:
        """A world length in pixels."""
        return float(d) * self.scale


# ------------------------------------------------------------------------------------ pygame
def _import_pygame(mode: str) -> Any:
    """Import pygame with the SDL environment set for ``mode``; returns the module."""
    global _DUMMY_SET_BY_US
    # The support banner goes to stdout, which would corrupt piped CLI output.
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    if mode == "rgb_array":
        # Off-screen frames need neither device: dummy drivers guarantee that no pygame call
        # can probe X11/Wayland or ALSA/Pulse on a server. (Human mode leaves audio alone:
        # it never opens it, and the user's own pygame code may want sound.)
        os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
        if "SDL_VIDEODRIVER" not in os.environ:
            os.environ["SDL_VIDEODRIVER"] = "dummy"
            _DUMMY_SET_BY_US = True
    import pygame
    import pygame.font

    if not pygame.font.get_init():
        pygame.font.init()  # the font module alone: no display, no audio
    return pygame


def _no_display_reason() -> str | None:
    """Why no window can open here, if that is known without probing SDL (which prints
    'XDG_RUNTIME_DIR is invalid' while it tries Wayland on a server)."""
    if sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    ):
        return "neither DISPLAY nor WAYLAND_DISPLAY is set"
    return None


def _warn_off_screen(reason: str) -> None:
    import gymnasium

    gymnasium.logger.warn(
        f"render_mode='human': no display available ({reason}); drawing off-screen instead."
        " Use render_mode='rgb_array', pymunk_fair.record_video or `pymunk-fair render` to"
        " get frames or a video."
    )


def _open_window(pygame: Any, size: tuple[int, int], title: str) -> Any:
    """Initialise ``pygame.display`` and open a window. Where no display exists, warn and
    draw off-screen (dummy driver) instead of failing, so a ``human`` script still runs on a
    server or in CI."""
    global _DUMMY_SET_BY_US, _HUMAN_WINDOWS
    if _DUMMY_SET_BY_US and not pygame.display.get_init():
        # An earlier rgb_array renderer chose "dummy" for its own safety, not the user:
        # a window was asked for now, so let SDL pick the real driver.
        os.environ.pop("SDL_VIDEODRIVER", None)
        _DUMMY_SET_BY_US = False
    user_driver = os.environ.get("SDL_VIDEODRIVER")
    if user_driver is None and not pygame.display.get_init():
        reason = _no_display_reason()
        if reason is not None:
            _warn_off_screen(reason)
            os.environ["SDL_VIDEODRIVER"] = "dummy"
            _DUMMY_SET_BY_US = True
    try:
        pygame.display.init()
    except pygame.error as exc:
        _warn_off_screen(str(exc))
        os.environ["SDL_VIDEODRIVER"] = "dummy"
        _DUMMY_SET_BY_US = True
        pygame.display.init()
    if user_driver is None and not _DUMMY_SET_BY_US and pygame.display.get_driver() in _HEADLESS:
        # Recent SDL 2 releases fall back to their offscreen driver without a word: say so.
        _warn_off_screen(f"SDL chose its {pygame.display.get_driver()!r} video driver")
    window = pygame.display.set_mode(size)
    pygame.display.set_caption(title)
    _HUMAN_WINDOWS += 1
    return window


def _require_reset(env: FairNavEnv) -> None:
    # Before the first reset there is no layout to draw; say so instead of an AttributeError.
    if getattr(env, "obs_batch", None) is None:
        raise RuntimeError("render() called before reset(): there is nothing to draw yet")


# ------------------------------------------------------------------------------------ renderer
class Renderer:
    """Draws one env; created by ``env.render()``.

    Parameters
    ----------
    env : the env to draw (its scenario's ``render`` block configures everything).
    mode : ``"rgb_array"`` (``render`` returns an ``(H, W, 3)`` uint8 frame) or ``"human"``
        (a window, ``render`` returns None).
    labels : draw each agent's index inside its disc.
    """

    def __init__(self, env: FairNavEnv, mode: str = "rgb_array", labels: bool = True) -> None:
        if mode not in ("rgb_array", "human"):
            raise ValueError(f"mode {mode!r}: expected 'rgb_array' or 'human'")
        _require_reset(env)
        self.mode = mode
        self.labels = labels
        sc = env.scenario
        self.config = sc.render
        self.camera = Camera.from_config(sc.render, sc.half_size)
        self.size = (self.camera.width, self.camera.height)
        pg = self._pg = _import_pygame(mode)
        self._window = None
        self._clock = None
        # Antialiased discs need pygame-ce >= 2.5; older releases still draw, with hard edges.
        self._circle = getattr(pg.draw, "aacircle", pg.draw.circle)
        if mode == "human":
            self._window = _open_window(pg, self.size, f"pymunk-fair: {sc.name}")
            self._clock = pg.time.Clock()
            # Pacing a window nobody can see would only slow tests and servers down.
            self._pace = pg.display.get_driver() not in _HEADLESS
        # 24-bit surfaces with R, G, B in memory order: a frame is then read out with one
        # memcpy (pygame.image.tobytes on the default 32-bit surface was 80% of render time).
        self._frame = pg.Surface(self.size, 0, 24, _RGB_MASKS)
        self._static = pg.Surface(self.size, 0, 24, _RGB_MASKS)
        s = self.camera.scale
        # The largest agent's (agents.radius without agent groups): goal rings fit every agent.
        self._r_agent = max(2.0, sc.largest_agent_radius * s)
        # One pixel radius per agent (agent groups may differ in size).
        self._r_agents = [max(2.0, r * s) for r in env.world.agent_radii.tolist()]
        # One pixel radius per obstacle (obstacle groups may differ in size).
        self._r_obstacle = [max(2.0, r * s) for r in env.world.obstacle_radius.tolist()]
        # A goal ring a few pixels wider than an agent: an agent sitting on its goal shows as
        # a disc inside a ring, and neighbouring formation slots (2 radii apart) stay apart.
        self._r_goal = self._r_agent + max(3.0, self._r_agent * 0.25)
        self._r_sensing = sc.observation.sensing_radius * s
        label_px = max(10, round(self._r_agent * 1.25))
        self._font_label = pg.font.Font(None, label_px)
        self._font_text = pg.font.Font(None, max(13, round(min(self.size) * 0.033)))
        self._labels: dict[int, Any] = {}
        self._moving_obstacles = env.world.moving_obstacles  # any group moves: draw per frame
        self._trail: deque[np.ndarray] = deque(maxlen=self.config.trail_length + 1)
        self._static_ready = False
        self.reset(env)

    # -------------------------------------------------------------------------- env hooks
    def reset(self, env: FairNavEnv) -> None:
        """A new episode: new layout (redraw the static layer), empty trails."""
        self._trail.clear()
        self._trail.append(env.world.agent_pos.copy())
        self._static_ready = False

    def after_step(self, env: FairNavEnv) -> None:
        """Record the agents' positions for the trails."""
        self._trail.append(env.world.agent_pos.copy())

    def render(self, env: FairNavEnv) -> np.ndarray | None:
        """Draw the current state: the frame for ``rgb_array``, None for ``human``."""
        _require_reset(env)
        if self.mode == "human" and self._window is None:
            return None  # the user closed the window: the env runs on, unseen and undrawn
        if not self._static_ready:
            self._draw_static(env)
            self._static_ready = True
        surf = self._frame
        surf.blit(self._static, (0, 0))
        self._draw_dynamic(env, surf)
        if self.mode == "human":
            pg = self._pg
            # Draining the event queue keeps the window responsive between steps.
            if any(e.type == pg.QUIT for e in pg.event.get()):
                self.close()
                return None
            self._window.blit(surf, (0, 0))
            pg.display.flip()
            if self._pace:
                self._clock.tick(self.config.fps)
            return None
        return self.frame_array()

    def frame_array(self) -> np.ndarray:
        """The last drawn frame as a fresh, writable ``(H, W, 3)`` uint8 array."""
        w, h = self.size
        surf = self._frame
        if surf.get_bytesize() != 3 or surf.get_masks()[:3] != _RGB_MASKS[:3]:
            # SDL may hand back another pixel format on some platforms: slow, always right.
            buf = self._pg.image.tobytes(surf, "RGB")
            return np.frombuffer(buf, dtype=np.uint8).reshape(h, w, 3).copy()
        rows = np.frombuffer(surf.get_buffer(), dtype=np.uint8).reshape(h, surf.get_pitch())
        return rows[:, : w * 3].reshape(h, w, 3).copy()  # rows may be padded past w*3 bytes

    def close(self) -> None:
        """Close the window (human mode); the display quits with the last window."""
        global _HUMAN_WINDOWS
        if self._window is not None:
            self._window = None
            _HUMAN_WINDOWS -= 1
            if _HUMAN_WINDOWS <= 0:
                _HUMAN_WINDOWS = 0
                self._pg.display.quit()

    # -------------------------------------------------------------------------- drawing
    def _px(self, points: np.ndarray) -> np.ndarray:
        return self.camera.world_to_pixel(points)

    def _disc(self, surf: Any, color: tuple, center: Any, radius: float, width: int = 0) -> None:
        self._circle(surf, color, (float(center[0]), float(center[1])), radius, width)

    def _draw_static(self, env: FairNavEnv) -> None:
        """Everything fixed for an episode: background, arena, grid, walls (and obstacles
        when they do not move). Drawn once per episode, blitted every frame."""
        pg, surf, cam = self._pg, self._static, self.camera
        surf.fill(_MARGIN_BG)
        h = env.scenario.half_size
        (ax, ay), (bx, by) = self._px(np.array([[-h, h], [h, -h]]))
        arena = pg.Rect(round(ax), round(ay), round(bx - ax), round(by - ay))
        surf.fill(_ARENA_BG, arena)
        # Grid every 0.25 of the half-size (0.25 world units in the default arena).
        step = h / 4.0
        for k in range(-3, 4):
            if k == 0:
                continue
            (u, _), = self._px(np.array([[k * step, 0.0]]))
            (_, v), = self._px(np.array([[0.0, k * step]]))
            pg.draw.line(surf, _GRID, (round(u), arena.top), (round(u), arena.bottom - 1))
            pg.draw.line(surf, _GRID, (arena.left, round(v)), (arena.right - 1, round(v)))
        (cu, cv), = self._px(np.zeros((1, 2)))
        axis = _mix(_GRID, _ARENA_EDGE, 0.35)
        pg.draw.line(surf, axis, (round(cu), arena.top), (round(cu), arena.bottom - 1))
        pg.draw.line(surf, axis, (arena.left, round(cv)), (arena.right - 1, round(cv)))
        pg.draw.rect(surf, _ARENA_EDGE, arena, 1)

        w = env.world
        for a, b, t in zip(w.wall_starts, w.wall_ends, w.wall_thickness, strict=True):
            self._draw_wall(surf, a, b, float(t), cam)
        if not self._moving_obstacles:
            self._draw_obstacles(surf, w.obstacle_pos)

    def _draw_wall(self, surf: Any, a: np.ndarray, b: np.ndarray, t: float, cam: Camera) -> None:
        d = b - a
        n = np.array([-d[1], d[0]]) / (np.linalg.norm(d) + 1e-12) * (t / 2.0)
        corners = self._px(np.array([a + n, b + n, b - n, a - n]))
        pts = [(float(x), float(y)) for x, y in corners]
        self._pg.draw.polygon(surf, _WALL, pts)
        self._pg.draw.aalines(surf, _WALL, True, pts)  # anti-aliased outline over the fill

    def _draw_obstacles(self, surf: Any, pos: np.ndarray) -> None:
        for c, r in zip(self._px(pos), self._r_obstacle, strict=True):
            self._disc(surf, _OBSTACLE, c, r)

    def _draw_dynamic(self, env: FairNavEnv, surf: Any) -> None:
        cfg = self.config
        pos = env.world.agent_pos
        n = len(pos)
        agent_px = self._px(pos)
        if self._moving_obstacles:
            self._draw_obstacles(surf, env.world.obstacle_pos)
        if cfg.show_sensing:
            for i in range(n):
                ring = _mix(_ARENA_BG, agent_color(i), 0.45)
                self._disc(surf, ring, agent_px[i], self._r_sensing, 1)
        if cfg.show_edges:  # under the markers, so that lines never hide what they join
            self._draw_edges(env, surf)
        self._draw_goals(env, surf)
        if cfg.trail_length > 0 and len(self._trail) > 1:
            self._draw_trails(surf, n)
        self._draw_agents(env, surf, agent_px)
        if cfg.show_overlay:
            self._draw_overlay(env, surf)

    def _draw_goals(self, env: FairNavEnv, surf: Any) -> None:
        """Targets as rings whose occupancy eta fills a pie clockwise from 12 o'clock; a
        formation's landmarks as diamonds."""
        pg = self._pg
        r = self._r_goal
        eta = env.obs_batch.eta
        appeared = env.appeared  # goals.appear: goals not there yet are not drawn
        for j, c in enumerate(self._px(env.targets)):
            if not appeared[j]:
                continue
            e = float(eta[j]) if j < len(eta) else 0.0
            cx, cy = float(c[0]), float(c[1])
            if e >= 0.999:
                self._disc(surf, _GOAL_FILL, c, r)
            elif e > 0.005:
                k = max(3, int(48 * e))
                angles = -math.pi / 2 + np.linspace(0.0, 2 * math.pi * e, k)
                pts = [(cx, cy)] + [(cx + r * math.cos(a), cy + r * math.sin(a)) for a in angles]
                pg.draw.polygon(surf, _GOAL_FILL, pts)
            self._disc(surf, _GOAL_RING, c, r, max(1, round(r * 0.12)))
        s = max(5.0, self._r_agent * 0.75)
        for c in self._px(env.landmarks):
            cx, cy = float(c[0]), float(c[1])
            pts = [(cx, cy - s), (cx + s, cy), (cx, cy + s), (cx - s, cy)]
            pg.draw.polygon(surf, _LANDMARK, pts)
            pg.draw.aalines(surf, _LANDMARK, True, pts)

    def _draw_edges(self, env: FairNavEnv, surf: Any) -> None:
        """The union of every agent's graph edges, sender -> receiver, between the entities'
        world positions (a wall sends from its point closest to the receiving agent)."""
        b = env.obs_batch
        pairs = []
        for i in range(b.edge_index.shape[0]):
            m = b.edge_mask[i].astype(bool)
            if not m.any():
                continue
            local = b.edge_index[i][:, m]
            pairs.append(b.node_entity[i][local])  # (2, E_i) entity indices
        if not pairs:
            return
        ent = np.unique(np.concatenate(pairs, axis=1).T, axis=0)
        # Agent-agent edges exist both ways; one line is enough for each pair.
        ent = np.unique(np.where(ent[:, :1] < ent[:, 1:], ent, ent[:, ::-1]), axis=0)
        positions = self._entity_positions(env, ent)
        color = _EDGE
        for (u0, v0), (u1, v1) in self._px(positions):
            self._pg.draw.aaline(surf, color, (u0, v0), (u1, v1))

    def _entity_positions(self, env: FairNavEnv, pairs: np.ndarray) -> np.ndarray:
        """World positions ``(E, 2, 2)`` of edge endpoints given entity index pairs."""
        w = env.world
        n = len(w.agent_pos)
        goal_nodes = env.landmarks if env.is_formation else env.targets
        table = np.concatenate([w.agent_pos, goal_nodes, w.obstacle_pos], axis=0)
        n_points = len(table)
        out = np.zeros((len(pairs), 2, 2))
        for k, (a, b) in enumerate(pairs):
            for slot, (e, other) in enumerate(((a, b), (b, a))):
                if e < n_points:
                    out[k, slot] = table[e]
                else:  # a wall: its closest point to the agent at the other end
                    wi = e - n_points
                    p0, p1 = w.wall_starts[wi], w.wall_ends[wi]
                    q = table[other] if other < n else table[0]
                    d = p1 - p0
                    t = np.clip(np.dot(q - p0, d) / max(np.dot(d, d), 1e-12), 0.0, 1.0)
                    out[k, slot] = p0 + t * d
        return out

    def _draw_trails(self, surf: Any, n: int) -> None:
        """Fading trails: the last ``trail_length`` positions, older ones lighter and smaller."""
        trail = np.stack(self._trail)  # (T, N, 2), oldest first
        px = self._px(trail)
        t_len = len(trail)
        pg = self._pg
        r_dot = max(1.5, self._r_agent * 0.28)
        for i in range(n):
            base = agent_color(i)
            for k in range(1, t_len):
                f = k / (t_len - 1)  # 0 oldest .. 1 newest
                col = _mix(_ARENA_BG, base, 0.15 + 0.6 * f)
                pg.draw.aaline(surf, col, tuple(px[k - 1, i]), tuple(px[k, i]))
                self._disc(surf, col, px[k, i], r_dot * (0.55 + 0.45 * f))

    def _label(self, i: int) -> Any:
        if i not in self._labels:
            col = agent_color(i)
            text = (255, 255, 255) if _luminance(col) < 150 else (30, 30, 30)
            self._labels[i] = self._font_label.render(str(i), True, text)
        return self._labels[i]

    def _draw_agents(self, env: FairNavEnv, surf: Any, px: np.ndarray) -> None:
        for i, c in enumerate(px):
            r = self._r_agents[i]
            col = agent_color(i)
            if env.finished[i]:
                # A finished agent gets a halo outside the goal ring: it is frozen on its goal.
                halo = self._r_goal + max(2.0, r * 0.2)
                self._disc(surf, _darker(col), c, halo, max(2, round(r * 0.14)))
            self._disc(surf, col, c, r)
            self._disc(surf, _darker(col), c, r, max(1, round(r * 0.1)))
            if self.labels and r >= 6:
                lab = self._label(i)
                surf.blit(lab, lab.get_rect(center=(round(c[0]), round(c[1]) + 1)))

    def _draw_overlay(self, env: FairNavEnv, surf: Any) -> None:
        sc = env.scenario
        fairness = env.episode_metrics()["fairness"]
        f_text = f"{fairness:.2f}" if abs(fairness) < 1000 else f"{fairness:.3g}"
        left = (
            f"step {env.step_count}/{sc.episode.length}   F {f_text}"
            f"   finished {int(np.count_nonzero(env.finished))}/{len(env.finished)}"
        )
        right = f"{sc.name}  {sc.reward.variant_name}"
        pad = max(6, round(min(self.size) * 0.015))
        img = self._font_text.render(left, True, _TEXT)
        surf.blit(img, (pad, pad))
        img = self._font_text.render(right, True, _TEXT)
        surf.blit(img, (self.size[0] - pad - img.get_width(), pad))
