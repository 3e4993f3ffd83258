"""Random placement of obstacles, walls, landmarks, agents and goals for one episode.

Order and rules follow the reference (obstacles and goals in 0.8 x arena, agents anywhere,
rejection sampling with minimum spacings), with these fixes: bodies keep a real clearance from
walls (surface gap, not a centre box that lets an agent spawn inside a wall); agents never
spawn overlapping an obstacle, or outside a walled arena; every group gives up after a bounded
number of tries with a one-line error instead of looping forever; and a scenario whose
placement could give up is refused before anything is drawn (:func:`placement_problem`: a
bound on the chance of failing, or trial placements where the bound cannot vouch for it).
:func:`place_episode` is what an env's reset calls: it retries the rare placement that still
gives up with the generator's next draws, and counts it.
"""

from __future__ import annotations

import logging
import math
import weakref
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from . import formation as formation_mod
from .geometry import _closest_points, _segment_constants
from .motion import landmark_position
from .scenario import Scenario, ScenarioError

__all__ = [
    "Layout",
    "MAX_FAILURE_CHANCE",
    "MAX_PLACEMENT_RETRIES",
    "MAX_TRIES_PER_BODY",
    "PLACEMENT_TRIALS",
    "PlacementError",
    "failure_bound",
    "place",
    "place_episode",
    "placement_problem",
]

#: Candidate draws allowed for one body before placement gives up.
MAX_TRIES_PER_BODY = 2000
_BLOCK = 64  # candidates drawn and tested at once
#: Candidates one body really gets: whole blocks, until MAX_TRIES_PER_BODY is reached.
_DRAWS_PER_BODY = -(-MAX_TRIES_PER_BODY // _BLOCK) * _BLOCK
#: Largest accepted chance that one placement gives up (bounded from above, see
#: :func:`placement_problem`).
MAX_FAILURE_CHANCE = 1e-6
#: Failed placements :func:`place_episode` retries before it gives up.
MAX_PLACEMENT_RETRIES = 10
#: Trial placements that check a scenario :func:`failure_bound` cannot vouch for.
PLACEMENT_TRIALS = 100
_TRIAL_SEED = 0x5EED_91AC

logger = logging.getLogger(__name__)


class PlacementError(ScenarioError):
    """The requested bodies do not fit their region with the requested spacings.

    ``certain``: the same scenario fails whatever the draws (too dense, or listed positions
    that overlap), so retrying with other draws cannot help.
    """

    def __init__(self, message: str, certain: bool = False) -> None:
        super().__init__(message)
        self.certain = certain

    def __reduce__(self):
        return (type(self), (str(self), self.certain))


@dataclass
class Layout:
    """Positions of everything at the start of an episode (world units).

    agents (N, 2); targets (G, 2): goals, or a formation's expected positions;
    landmarks (L, 2): a formation's landmarks (L = 0 in navigation); obstacles (O, 2):
    obstacle centres (for moving obstacles, the motion's anchor), group after group;
    wall_starts, wall_ends (W, 2) and wall_thickness (W,).
    """

    agents: np.ndarray
    targets: np.ndarray
    landmarks: np.ndarray
    obstacles: np.ndarray
    wall_starts: np.ndarray
    wall_ends: np.ndarray
    wall_thickness: np.ndarray
    #: Failed placements before this one (:func:`place_episode`); 0 from :func:`place`.
    retries: int = 0
    #: A moving landmark's anchor (2,): landmark 0 as placed, before its motion's start
    #: (``formation.landmark_motion``); None when the landmarks do not move.
    landmark_anchor: np.ndarray | None = None


def _region(scenario: Scenario, block, default_scale: float | None = None) -> np.ndarray:
    if block.region is not None:
        return np.asarray(block.region, dtype=np.float64)
    scale = block.region_scale if default_scale is None else default_scale
    h = scenario.half_size * scale
    return np.array([[-h, -h], [h, h]])


class _Neighbours:
    """Placed points hashed on a grid of cell side ``distance``.

    :meth:`clear` tells whether a point keeps ``distance`` from every placed point by looking
    at the 3 x 3 cells around it only, so placing n bodies costs O(n) instead of O(n^2): a
    point outside those cells is at least one cell side away. Points are kept as Python
    floats: a few placed points per cell are tested faster in plain float arithmetic than
    through numpy calls, with the same IEEE operations (``sqrt(dx*dx + dy*dy)``, as
    :func:`~pymunk_fair.geometry.pairwise_distances`).
    """

    def __init__(self, distance: float, points: np.ndarray | None = None) -> None:
        self.distance = float(distance)
        self.count = 0
        self._cells: dict[tuple[int, int], list[tuple[float, float]]] = {}
        for p in (np.asarray(points).tolist() if points is not None else ()):
            self.add(p)

    def add(self, p) -> None:
        """Add the point ``p`` (x, y)."""
        self.count += 1
        if self.distance > 0:
            x, y = float(p[0]), float(p[1])
            cell = (math.floor(x / self.distance), math.floor(y / self.distance))
            self._cells.setdefault(cell, []).append((x, y))

    def clear(self, p) -> bool:
        """Whether ``p`` (x, y) keeps ``distance`` from every placed point."""
        d = self.distance
        if d <= 0 or not self.count:
            return True
        x, y = float(p[0]), float(p[1])
        cx, cy = math.floor(x / d), math.floor(y / d)
        cells = self._cells
        sqrt = math.sqrt
        for i in (cx - 1, cx, cx + 1):
            for j in (cy - 1, cy, cy + 1):
                for qx, qy in cells.get((i, j), ()):
                    dx = x - qx
                    dy = y - qy
                    if sqrt(dx * dx + dy * dy) < d:
                        return False
        return True


def _sample(
    rng: np.random.Generator,
    count: int,
    region: np.ndarray,
    ok: Callable[[np.ndarray], np.ndarray | None],
    min_spacing: float,
    what: str,
    keep_from: tuple[_Neighbours, ...] = (),
) -> np.ndarray:
    """Rejection-sample ``count`` points in ``region`` that pass ``ok`` (vectorised over a
    block of candidates), keep ``min_spacing`` from each other and clear every ``keep_from``.

    Candidates are drawn in blocks of ``_BLOCK`` and the first one that passes is kept.
    """
    placed = np.zeros((count, 2))
    own = _Neighbours(min_spacing)
    low = region[0]
    span = region[1] - region[0]
    for k in range(count):
        tries = 0
        while True:
            if tries >= MAX_TRIES_PER_BODY:
                lo, hi = region.tolist()
                raise PlacementError(
                    f"{what}: could not place {count} bodies in region {lo}..{hi} with "
                    f"min_spacing {min_spacing:g} ({k} placed, gave up after "
                    f"{MAX_TRIES_PER_BODY} tries for one body); enlarge the region or reduce "
                    "the count or spacing"
                )
            # What rng.uniform(low, high, (_BLOCK, 2)) draws, bit for bit (low + range * u
            # with the same doubles), without its per-call argument checks.
            cand = rng.random((_BLOCK, 2))
            cand *= span
            cand += low
            tries += _BLOCK
            passes = ok(cand)
            points = cand.tolist()
            hit = next((p for p in (points if passes is None else
                                    (points[i] for i in np.flatnonzero(passes)))
                        if own.clear(p) and all(g.clear(p) for g in keep_from)), None)
            if hit is not None:
                placed[k] = hit
                own.add(hit)
                break
    return placed


# ---------------------------------------------------------------------------------------------
# How likely a placement is to give up


@dataclass
class _Group:
    """What one rejection-sampled group asks of placement, for :func:`placement_problem`.

    ``keep_out``: (number of points, distance, box they lie in) of the placed points every
    candidate must keep that distance from (the group's own earlier bodies are ``count - 1``
    points at ``spacing`` in its region); ``fixed_keep_out``: fixed points (P, 2) with their
    distances (P,).
    """

    what: str
    count: int
    region: np.ndarray
    radius: float  # the distance kept from walls is radius + thickness / 2 + walls.clearance
    spacing: float
    keep_out: list[tuple[int, float, np.ndarray]]
    fixed_keep_out: tuple[np.ndarray, np.ndarray] | None = None


def _box_area(lo: np.ndarray, hi: np.ndarray) -> float:
    return float(np.prod(np.maximum(hi - lo, 0.0)))


def _free_share(scenario: Scenario, group: _Group) -> float:
    """A lower bound on the share of the group's region in which a candidate passes every
    test, whatever the other bodies' places and the random walls: the region (inside the
    arena walls) less every area a candidate could be refused in, summed as if none
    overlapped."""
    lo, hi = group.region[0], group.region[1]
    area = _box_area(lo, hi)
    gap = scenario.walls.clearance
    r = group.radius
    if scenario.world.bounds == "walls":
        inner = scenario.half_size - r - gap  # centres this close to the arena walls pass
        lo, hi = np.maximum(lo, -inner), np.minimum(hi, inner)
    free = _box_area(lo, hi)
    if free <= 0.0:
        return 0.0
    # Walls: a candidate is refused within w = r + t/2 + gap of a wall's midline, a capsule
    # of area 2 L w + pi w^2, and never more than the part of its bounding box in the region.
    segs = scenario.walls.segments
    if segs:
        a = np.array([sg.start for sg in segs], dtype=np.float64)
        b = np.array([sg.end for sg in segs], dtype=np.float64)
        w = np.array([sg.thickness for sg in segs]) / 2.0 + r + gap
        length = np.hypot(*(b - a).T)
        capsule = 2.0 * length * w + math.pi * w * w
        box_lo = np.maximum(np.minimum(a, b) - w[:, None], lo)
        box_hi = np.minimum(np.maximum(a, b) + w[:, None], hi)
        clipped = np.prod(np.maximum(box_hi - box_lo, 0.0), axis=1)
        free -= float(np.minimum(capsule, clipped).sum())
    cfg = scenario.walls
    if cfg.random_count:
        w = cfg.thickness / 2.0 + r + gap
        longest = 2.0 * cfg.half_length[1] * scenario.half_size
        free -= cfg.random_count * (2.0 * longest * w + math.pi * w * w)
    # Placed points: a disc of radius d each, at most the part of their box grown by d that
    # lies in the region.
    for n, d, box in group.keep_out:
        if n > 0 and d > 0.0:
            reach = _box_area(np.maximum(box[0] - d, lo), np.minimum(box[1] + d, hi))
            free -= n * min(math.pi * d * d, reach)
    if group.fixed_keep_out is not None:
        pts, d = group.fixed_keep_out
        box_lo = np.maximum(pts - d[:, None], lo)
        box_hi = np.minimum(pts + d[:, None], hi)
        clipped = np.prod(np.maximum(box_hi - box_lo, 0.0), axis=1)
        free -= float(np.minimum(math.pi * d * d, clipped).sum())
    return max(free, 0.0) / area


def _groups(scenario: Scenario) -> list[_Group]:
    """The rejection-sampled groups of a layout, in placement order."""
    out: list[_Group] = []
    agent_r = scenario.largest_agent_radius  # agent groups: every agent as the largest
    ag_cfg = scenario.agents
    fixed_agents = None if ag_cfg.points is None else np.asarray(ag_cfg.points, np.float64)
    groups = scenario.obstacle_groups
    earlier: list[tuple[int, np.ndarray]] = []  # random obstacles of the groups before
    fixed_earlier: list[np.ndarray] = []
    for k, (cfg, n) in enumerate(zip(groups, scenario.obstacle_counts, strict=True)):
        what = "obstacles" if len(groups) == 1 else f"obstacles.{k}"
        d = cfg.min_spacing
        if cfg.points is None and n:
            fixed: list[tuple[np.ndarray, np.ndarray]] = []
            if fixed_earlier:
                pts = np.vstack(fixed_earlier)
                fixed.append((pts, np.full(len(pts), d)))
            if fixed_agents is not None:
                fixed.append((fixed_agents, np.full(len(fixed_agents), agent_r + cfg.radius)))
            region = _region(scenario, cfg)
            out.append(_Group(
                what, n, region, cfg.radius, d,
                [(n - 1, d, region)] + [(m, d, box) for m, box in earlier],
                (np.vstack([f[0] for f in fixed]), np.concatenate([f[1] for f in fixed]))
                if fixed else None,
            ))
            earlier.append((n, region))
        elif cfg.points is not None:
            fixed_earlier.append(np.asarray(cfg.points, np.float64))
    form = scenario.formation
    if form is not None and form.landmarks is None and (
            formation_mod.landmark_count(form) == 1 or getattr(form, "start", None) is None):
        h = scenario.half_size * form.landmark_region_scale
        out.append(_Group("formation.landmarks", 1, np.array([[-h, -h], [h, h]]), agent_r,
                          0.0, []))

    # Agents and goals keep their clearance from every obstacle (agents at least r + r_o).
    def obstacle_keep_out(clearance: float, bodies: bool) -> tuple[list, tuple | None]:
        rand, fixed_pts, fixed_d = [], [], []
        for cfg, n in zip(groups, scenario.obstacle_counts, strict=True):
            d = max(clearance, agent_r + cfg.radius) if bodies else clearance
            if cfg.points is None:
                rand.append((n, d, _region(scenario, cfg)))
            else:
                fixed_pts.append(np.asarray(cfg.points, np.float64))
                fixed_d.append(np.full(len(cfg.points), d))
        fixed = ((np.vstack(fixed_pts), np.concatenate(fixed_d)) if fixed_pts else None)
        return rand, fixed

    if ag_cfg.points is None:
        rand, fixed = obstacle_keep_out(ag_cfg.obstacle_clearance, True)
        region = _region(scenario, ag_cfg)
        out.append(_Group("agents", scenario.n_agents, region, agent_r, ag_cfg.min_spacing,
                          [(scenario.n_agents - 1, ag_cfg.min_spacing, region)] + rand, fixed))
    g_cfg = scenario.goals
    if form is None and g_cfg.points is None:
        rand, fixed = obstacle_keep_out(g_cfg.obstacle_clearance, False)
        region = _region(scenario, g_cfg)
        out.append(_Group("goals", scenario.n_goals, region, agent_r, g_cfg.min_spacing,
                          [(scenario.n_goals - 1, g_cfg.min_spacing, region)] + rand, fixed))
    return out


def failure_bound(scenario: Scenario) -> float:
    """An upper bound on the chance that one placement of ``scenario``'s randomly placed
    groups gives up (at most 1; 1 when the bound cannot vouch for it).

    When the bodies placed so far, their spacings and clearances and the walls can cover at
    most a share ``1 - p`` of a group's region whatever their places (every keep-out area
    summed as if none overlapped, the random walls at their longest), each candidate passes
    with a chance of at least ``p``; one body then misses all of its 2,048 candidates with a
    chance of at most ``(1 - p) ** 2048``, a group of ``n`` bodies with at most ``n`` times
    that, and the groups' chances add up. Exact for spread-out bodies, pessimistic for dense
    ones (it counts overlapping keep-out areas twice).
    """
    total = 0.0
    for group in _groups(scenario):
        p = _free_share(scenario, group)
        if p <= 0.0:
            return 1.0
        if p < 1.0:
            total += group.count * math.exp(_DRAWS_PER_BODY * math.log1p(-p))
    return min(total, 1.0)


def placement_problem(scenario: Scenario, trials: int = PLACEMENT_TRIALS) -> str | None:
    """None when placing ``scenario`` is safe, else the one-line reason.

    Safe means: :func:`failure_bound` is at most :data:`MAX_FAILURE_CHANCE`; or, where the
    bound cannot vouch for the scenario (dense groups, formation positions drawn per
    episode), none of ``trials`` trial placements from a fixed seed gives up. No trial
    failing in 100 puts the chance of one placement failing below 3% with 95% confidence;
    :func:`place_episode` retries the rare failure. The trials draw from a generator of
    their own, so an env's draws do not depend on them.
    """
    if failure_bound(scenario) <= MAX_FAILURE_CHANCE:
        return None
    rng = np.random.default_rng(_TRIAL_SEED)
    for k in range(trials):
        try:
            _place(scenario, rng)
        except PlacementError as exc:
            if exc.certain:
                return str(exc)
            return (f"{exc} (in trial placement {k + 1} of {trials}: placement would give "
                    "up in some episodes)")
    return None


#: placement_problem of the scenarios placed so far, by id (a scenario is not changed once
#: built; the entry goes with the scenario).
_CHECKED: dict[int, tuple[weakref.ref, str | None]] = {}


def _checked_problem(scenario: Scenario) -> str | None:
    """:func:`placement_problem`, computed once per scenario object (every reset asks)."""
    key = id(scenario)
    hit = _CHECKED.get(key)
    if hit is not None and hit[0]() is scenario:
        return hit[1]
    problem = placement_problem(scenario)

    def forget(ref: weakref.ref, key: int = key) -> None:
        if _CHECKED.get(key, (None,))[0] is ref:
            del _CHECKED[key]

    _CHECKED[key] = (weakref.ref(scenario, forget), problem)
    return problem


def _fixed(points, what: str) -> np.ndarray:
    arr = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if not np.isfinite(arr).all():
        raise PlacementError(f"{what}: points must be finite", certain=True)
    return arr


def _random_walls(
    scenario: Scenario, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    cfg = scenario.walls
    h = scenario.half_size
    starts, ends = [], []
    for k in range(cfg.random_count):
        if k % 2 == 0:  # walls come in mirrored pairs at +wp and -wp (reference)
            wp = rng.uniform(*cfg.position) * h
        axis = wp if k % 2 == 0 else -wp
        half = rng.uniform(*cfg.half_length) * h
        if rng.random() < 0.5:  # horizontal: spans x in [-L, L] at y = axis
            starts.append((-half, axis))
            ends.append((half, axis))
        else:  # vertical: spans y in [-L, L] at x = axis
            starts.append((axis, -half))
            ends.append((axis, half))
    thickness = np.full(len(starts), cfg.thickness)
    return np.array(starts).reshape(-1, 2), np.array(ends).reshape(-1, 2), thickness


def _bound_walls(scenario: Scenario) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if scenario.world.bounds != "walls":
        return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0)
    t = scenario.world.bound_thickness
    c = scenario.half_size + t / 2.0  # inner surface on the arena edge
    corners = np.array([[-c, -c], [c, -c], [c, c], [-c, c]])
    return corners, np.roll(corners, -1, axis=0), np.full(4, t)


def place(scenario: Scenario, rng: np.random.Generator) -> Layout:
    """Draw one episode's layout from ``rng``.

    Raises
    ------
    PlacementError
        A group does not fit (one line naming the group, region and spacing). Before
        drawing anything, a scenario whose placement is not safe is refused, ``certain``
        (:func:`placement_problem`, checked once per scenario object).
    """
    problem = _checked_problem(scenario)
    if problem is not None:
        raise PlacementError(problem, certain=True)
    return _place(scenario, rng)


def _place(scenario: Scenario, rng: np.random.Generator) -> Layout:
    """:func:`place` without the check of the scenario."""
    # Walls first so every body can keep clear of them.
    listed_s = np.array([s.start for s in scenario.walls.segments]).reshape(-1, 2)
    listed_e = np.array([s.end for s in scenario.walls.segments]).reshape(-1, 2)
    listed_t = np.array([s.thickness for s in scenario.walls.segments])
    rs, re, rt = _random_walls(scenario, rng)
    bs, be, bt = _bound_walls(scenario)
    wall_starts = np.vstack([listed_s, rs, bs])
    wall_ends = np.vstack([listed_e, re, be])
    wall_thickness = np.concatenate([listed_t, rt, bt])
    gap = scenario.walls.clearance

    # The walls' constants once per layout (closest_points_on_segments computes them on
    # every call, with the same operations: the same distances, bit for bit).
    seg, length_sq = _segment_constants(wall_starts, wall_ends)

    def clear_of_walls(radius: float, inside: bool = False):
        """Candidate test: clear of every wall by ``radius`` (and the gap); ``inside``: also
        within a walled arena (a region larger than the arena would put some outside)."""
        if len(wall_starts) == 0:
            return lambda cand: None  # every candidate passes
        least = radius + wall_thickness[None, :] / 2.0 + gap
        edge = scenario.half_size if inside and len(bs) else None

        def ok(cand: np.ndarray) -> np.ndarray:
            _, dist = _closest_points(cand, wall_starts, seg, length_sq)
            passes = (dist >= least).all(axis=1)
            if edge is not None:
                passes &= (np.abs(cand) < edge).all(axis=1)
            return passes

        return ok

    # Obstacles, group after group: each group in its own region, clear of walls by its own
    # radius, keeping its min_spacing among its obstacles and from the earlier groups'.
    # Listed agents: random obstacles keep clear of them (no agent starts inside an obstacle).
    groups = scenario.obstacle_groups
    # With agent groups every agent (and goal) is placed as if it had the largest radius of
    # any group: no agent starts overlapping another, an obstacle or a wall, and every goal
    # can be reached by every agent; without groups this is agents.radius.
    agent_r = scenario.largest_agent_radius
    fixed_agents = (None if scenario.agents.points is None
                    else _fixed(scenario.agents.points, "agents"))
    placed: list[np.ndarray] = []
    for k, (obs_cfg, n_obs) in enumerate(zip(groups, scenario.obstacle_counts, strict=True)):
        what = "obstacles" if len(groups) == 1 else f"obstacles.{k}"
        if obs_cfg.points is not None:
            group = _fixed(obs_cfg.points, what)
        elif n_obs == 0:
            group = np.zeros((0, 2))
        else:
            earlier = (_Neighbours(obs_cfg.min_spacing, np.vstack(placed)),) if placed else ()
            if fixed_agents is not None:
                earlier += (_Neighbours(agent_r + obs_cfg.radius, fixed_agents),)
            group = _sample(
                rng, n_obs, _region(scenario, obs_cfg), clear_of_walls(obs_cfg.radius),
                obs_cfg.min_spacing, what, keep_from=earlier,
            )
        placed.append(group)
    obstacles = placed[0] if len(placed) == 1 else np.vstack(placed)

    # Formation landmarks.
    form = scenario.formation
    if form is None:
        landmarks = np.zeros((0, 2))
    else:
        n_land = formation_mod.landmark_count(form)
        if form.landmarks is not None:
            landmarks = _fixed(form.landmarks, "formation.landmarks")
            if len(landmarks) != n_land:
                raise PlacementError(
                    f"formation.landmarks: {form.shape} needs {n_land} landmark(s), "
                    f"got {len(landmarks)}", certain=True
                )
        else:
            h = scenario.half_size * form.landmark_region_scale
            region = np.array([[-h, -h], [h, h]])
            start = getattr(form, "start", None)
            if n_land == 1:
                landmarks = _sample(
                    rng, 1, region, clear_of_walls(agent_r), 0.0, "formation.landmarks"
                )
            else:
                # A line: its far end must fit in the arena; a random start near the centre may
                # fit no direction, so draw starts until one does (bounded like every group).
                for _ in range(MAX_TRIES_PER_BODY):
                    first = (
                        _fixed([start], "formation.start")
                        if start is not None
                        else _sample(rng, 1, region, clear_of_walls(agent_r), 0.0,
                                     "formation.landmarks")
                    )
                    try:
                        second = formation_mod.second_landmark(
                            form, first[0], rng, scenario.half_size
                        )
                        break
                    except ValueError as exc:
                        if start is not None:  # every direction was tried
                            raise PlacementError(f"formation: {exc}", certain=True) from None
                else:
                    raise PlacementError(
                        f"formation: no line start in the landmark region fits a line of length "
                        f"{form.length} after {MAX_TRIES_PER_BODY} tries"
                    )
                landmarks = np.vstack([first, second[None, :]])
    # A moving landmark: the placed landmark 0 anchors the motion law, and every landmark is
    # moved with landmark 0 to where the law puts it at the start (a circular path starts on
    # its circle, not at its centre).
    anchor = None
    if form is not None and form.landmark_motion.moving:
        anchor = landmarks[0].copy()
        start = landmark_position(form.landmark_motion, anchor, 0.0, scenario.half_size)
        landmarks = landmarks + (start - anchor)

    # Agents: never overlapping an obstacle (at least r + r_o from its centre, whatever
    # obstacle_clearance says) and, in a walled arena, inside it.
    ag_cfg = scenario.agents
    n_agents = scenario.n_agents
    radii = [obs_cfg.radius for obs_cfg in groups]
    if fixed_agents is not None:
        agents = fixed_agents
        for k, group in enumerate(placed):
            if len(group) == 0:
                continue
            gap_sq = ((agent_r + radii[k]) * (1.0 - 1e-9)) ** 2  # touching is not overlapping
            d_sq = ((agents[:, None, :] - group[None, :, :]) ** 2).sum(axis=-1)
            if (d_sq < gap_sq).any():
                i, j = np.argwhere(d_sq < gap_sq)[0]
                raise PlacementError(
                    f"agents.points: agent {i} at {tuple(agents[i].tolist())} overlaps an "
                    f"obstacle at {tuple(group[j].tolist())} (centres closer than "
                    f"agents.radius + its radius = {agent_r + radii[k]:g})",
                    certain=groups[k].points is not None,
                )
    else:
        least = [max(ag_cfg.obstacle_clearance, agent_r + r) for r in radii]
        if all(d == ag_cfg.obstacle_clearance for d in least):
            keep = (_Neighbours(ag_cfg.obstacle_clearance, obstacles),)
        else:  # obstacle_clearance is below some group's r + r_o: each group its own
            keep = tuple(_Neighbours(d, group) for d, group in zip(least, placed, strict=True))
        if scenario.has_leader:
            # The leader starts on its path, at landmark 0; the others are drawn (in agent
            # order) keeping min_spacing from it.
            leader = landmarks[:1].copy()
            others = _sample(
                rng, n_agents - 1, _region(scenario, ag_cfg),
                clear_of_walls(agent_r, inside=True), ag_cfg.min_spacing, "agents",
                keep_from=keep + (_Neighbours(ag_cfg.min_spacing, leader),),
            )
            agents = np.insert(others, form.landmark_motion.agent, leader[0], axis=0)
        else:
            agents = _sample(
                rng, n_agents, _region(scenario, ag_cfg),
                clear_of_walls(agent_r, inside=True), ag_cfg.min_spacing, "agents",
                keep_from=keep,
            )

    # Goals, or the formation's expected positions.
    if form is None:
        g_cfg = scenario.goals
        if g_cfg.points is not None:
            targets = _fixed(g_cfg.points, "goals")
        else:
            targets = _sample(
                rng, scenario.n_goals, _region(scenario, g_cfg),
                clear_of_walls(agent_r), g_cfg.min_spacing, "goals",
                keep_from=(_Neighbours(g_cfg.obstacle_clearance, obstacles),),
            )
    else:
        # With a leader, its followers (every other agent) take the slots.
        followers = (np.delete(agents, form.landmark_motion.agent, axis=0)
                     if scenario.has_leader else agents)
        targets = np.asarray(
            formation_mod.expected_positions(
                form, landmarks, scenario.n_formation_agents, rng, followers),
            dtype=np.float64,
        )
        # Two agents cannot share a slot (fixed shapes are refused by the schema already;
        # this catches the ones drawn per episode: random landmarks or angle).
        problem = formation_mod.slot_problem(targets, agent_r)
        if problem is not None:
            raise PlacementError(f"formation.{form.shape}: {problem}")
    return Layout(
        agents=agents,
        targets=targets,
        landmarks=landmarks,
        obstacles=obstacles,
        wall_starts=wall_starts,
        wall_ends=wall_ends,
        wall_thickness=wall_thickness,
        landmark_anchor=anchor,
    )


def place_episode(
    scenario: Scenario, rng: np.random.Generator, retries: int = MAX_PLACEMENT_RETRIES
) -> Layout:
    """:func:`place` for an env's reset: a placement that gives up is retried with the
    generator's next draws, up to ``retries`` times, so that a rare unlucky draw does not end
    a long training. Each retry is logged (``pymunk_fair.placement``, level WARNING) and
    counted in the returned layout's ``retries``. A ``certain`` failure (the scenario fails
    whatever the draws) is raised at once; the same generator state gives the same layout and
    the same retries.
    """
    failed = 0
    while True:
        try:
            layout = place(scenario, rng)
        except PlacementError as exc:
            if exc.certain:
                raise
            if failed >= retries:
                raise PlacementError(
                    f"{exc} (and again on {retries} retries with the next draws)") from None
            failed += 1
            logger.warning("%s: placement gave up (%s); retrying with the next draws "
                           "(retry %d of %d)", scenario.name, exc, failed, retries)
            continue
        layout.retries = failed
        return layout
