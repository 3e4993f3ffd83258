"""Moving formations and moving / appearing goals: ``formation.landmark_motion``,
``goals.motion``, ``goals.appear`` and the tracking error (docs/formations.md, "Moving
landmarks"; docs/scenarios.md)."""

from __future__ import annotations

import hashlib
import math

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment
from test_batched import _assert_same_run

import pymunk_fair
from pymunk_fair.formation import LandmarkMotion
from pymunk_fair.motion import landmark_position
from pymunk_fair.scenario import ScenarioError, load_scenario
from pymunk_fair.vector import make_vector_env

LM = "formation__landmark_motion__"


def _lm(**fields) -> dict:
    """Overrides of formation.landmark_motion's fields."""
    return {LM + k: v for k, v in fields.items()}


# ------------------------------------------------------------------------------ validation
@pytest.mark.parametrize(
    ("scenario", "overrides", "says"),
    [
        ("formation-circle", _lm(kind="linear", velocity=[True, 0.0]),
         "formation.circle.landmark_motion.velocity: expected a number, got a boolean"),
        ("formation-circle", _lm(kind="circular", period=True),
         "formation.circle.landmark_motion.period: expected a number, got a boolean"),
        ("formation-circle", _lm(kind="leader", agent=False),
         "formation.circle.landmark_motion.agent: expected a number, got a boolean"),
        ("formation-circle", _lm(kind="spin"), "formation.circle.landmark_motion.kind: "),
        ("formation-circle", _lm(kind="waypoints", points=[[0.0, 0.0]]),
         "formation.circle.landmark_motion: waypoints motion needs at least 2 points"),
        ("formation-circle", _lm(kind="waypoints", points=[[0.1, 0.0], [0.1, 0.0]]),
         "formation.circle.landmark_motion: waypoints motion needs at least 2 distinct points"),
        ("formation-circle", _lm(kind="circular", radius=0.0),
         "formation.circle.landmark_motion.radius: "),
        ("formation-circle", _lm(kind="waypoints", points=[[0, 0], [1, 0]], speed=-1.0),
         "formation.circle.landmark_motion.speed: "),
        ("formation-circle", _lm(kind="linear", margin=1.0),
         "formation.landmark_motion.margin: 1 is not less than the arena's half-size 1"),
        ("formation-circle", _lm(kind="leader", agent=3),
         "formation.landmark_motion.agent: 3 is not an agent index: agents.count is 3"),
        ("formation-circle", {**_lm(kind="leader"), "agents__count": 1},
         "formation.landmark_motion.kind: leader needs at least 2 agents"),
        ("formation-circle", _lm(kind="leader", path="linear", velocity=[3.0, 0.0]),
         "formation.landmark_motion: the leader's speed 3 is more than world.max_speed 2"),
        ("formation-circle", {**_lm(kind="leader"),
                              "agents__points": [[0, 0], [0.3, 0], [0, 0.3]]},
         "agents.points: cannot be listed with a leader"),
        ("formation-circle", {"goals__motion__kind": "circular"},
         "goals.motion: moves navigation goals; a formation has no goals"),
        ("formation-circle", {"goals__appear__count": 1, "goals__appear__steps": [3]},
         "goals.appear: makes navigation goals appear; a formation has no goals"),
        ("nav3", {"goals__appear__count": 1, "goals__appear__steps": [3]},
         "goals.appear.count: 1 of 3 goals appear later, leaving 2 at the start for 3 agents"),
        ("nav3", {"goals__count": 4, "goals__appear__count": 1, "goals__appear__steps": [0]},
         "goals.appear.steps: 0: a goal appears at step 1 or later"),
        ("nav3", {"goals__count": 4, "goals__appear__count": 1,
                  "goals__appear__steps": [True]},
         "goals.appear.steps: expected a number, got a boolean"),
        ("nav3", {"goals__count": 4, "goals__appear__count": True,
                  "goals__appear__steps": [2]},
         "goals.appear.count: expected a number, got a boolean"),
        ("nav3", {"goals__count": 5, "goals__appear__count": 2, "goals__appear__steps": [2]},
         "goals.appear.steps: lists 1 step(s) but count is 2"),
        ("nav3", {"goals__count": 4, "goals__appear__count": 1},
         "goals.appear: count 1: give either steps"),
        ("nav3", {"goals__count": 4, "goals__appear__count": 1, "goals__appear__steps": [40]},
         "goals.appear: a goal appears at step 40, after the episode's last step 25"),
        ("nav3", {"goals__count": 4, "goals__appear__count": 1,
                  "goals__appear__between": [6, 2]},
         "goals.appear.between: [6, 2]: expected 1 <= low <= high"),
        ("nav3", {"goals__appear__steps": [3]},
         "goals.appear.count: is 0 (off), so steps and between must not be set"),
    ],
)
def test_bad_motion_is_one_line_naming_the_field(scenario, overrides, says):
    with pytest.raises(ScenarioError) as err:
        load_scenario(scenario, **overrides)
    message = str(err.value)
    assert "\n" not in message
    assert message.startswith(f"{scenario}: {says}"), message


def test_defaults_are_off():
    sc = load_scenario("formation-circle")
    assert sc.formation.landmark_motion.kind == "static" and not sc.targets_move
    assert not sc.has_leader and sc.n_formation_agents == sc.n_agents
    nav = load_scenario("nav3")
    assert nav.goals.motion.kind == "static" and nav.goals.appear.count == 0
    assert not nav.targets_move


def test_bundled_moving_scenarios_load_by_name():
    moving = load_scenario("formation-circle-moving")
    assert moving.formation.landmark_motion.kind == "circular" and moving.targets_move
    leader = load_scenario("formation-circle-leader")
    assert leader.has_leader and leader.n_goals == leader.n_agents - 1
    assert {"formation-circle-moving", "formation-circle-leader"} <= set(
        pymunk_fair.bundled_scenarios())


# ------------------------------------------------------------ off: bit-identical to today
#: Info and metric keys added after the digests below were recorded (the other fairness
#: measures); everything that existed then must keep its bits.
LATER_KEYS = {"fairness_jain", "fairness_gini", "fairness_maxmin", "fairness_time",
              "fairness_energy", "energy_total"}


def _feed(h, value) -> None:
    if isinstance(value, dict):
        for k in sorted(value):
            if k in LATER_KEYS:
                continue
            h.update(str(k).encode())
            _feed(h, value[k])
    elif isinstance(value, (list, tuple)):
        for v in value:
            _feed(h, v)
    elif isinstance(value, np.ndarray):
        h.update(str(value.dtype).encode())
        h.update(np.ascontiguousarray(value).tobytes())
    else:
        h.update(repr(value).encode())


def _digest(name: str, overrides: dict, steps: int = 40, num_envs: int = 0) -> str:
    """Digest of a random-action run: the single env (``num_envs`` 0: observations,
    rewards, terminations, infos and the state) or the vector env."""
    h = hashlib.sha256()
    rng = np.random.default_rng(5)
    if num_envs:
        env = make_vector_env(name, num_envs, seed=9, **overrides)
        _feed(h, env.reset())
        for _ in range(steps):
            s = env.step(rng.integers(0, 5, (num_envs, env.n_agents)))
            _feed(h, [s.obs, s.reward, s.active, s.finished, s.ended, s.final_obs,
                      s.episode_metrics])
        return h.hexdigest()[:16]
    env = pymunk_fair.parallel_env(name, **overrides)
    _feed(h, env.reset(seed=9))
    for _ in range(steps):
        if not env.agents:
            _feed(h, env.reset())
            continue
        _feed(h, env.step({a: int(rng.integers(5)) for a in env.agents}))
        _feed(h, env.state())
    return h.hexdigest()[:16]


# Digests of the same runs before these switches existed (main at 0fadd4f): with every switch
# off, the same operations and the same draws give the same bits.
BEFORE = [
    ("formation-circle", {}, 0, "ee024844f0b49af8"),
    ("formation-circle", {"formation__phase": "turning", "reward__assignment": "random"}, 0,
     "fac2827d07ed5dbe"),
    ("formation-line", {}, 3, "83ea5d04cfd02ba8"),
    ("formation-arrow", {"episode__finish_on": "any_free_goal"}, 2, "bf5824955770ac80"),
    ("nav3", {}, 0, "e5cacfd3a914d500"),
    ("nav3", {"goals__count": 5, "reward__assignment": "random"}, 3, "0964e09edab456ca"),
    # Moving obstacles: their motion law moved to pymunk_fair.motion unchanged.
    ("nav3", {"obstacles__motion__kind": "waypoints",
              "obstacles__motion__points": [[0.0, 0.0], [0.3, 0.0], [0.3, 0.3]]}, 2,
     "7ec49c45a83b4cd3"),
    ("nav3", {"obstacles__motion__kind": "linear", "obstacles__motion__velocity": [0.4, 0.1]},
     0, "3d6838a2846fe5ce"),
]


@pytest.mark.parametrize(("name", "overrides", "num_envs", "digest"), BEFORE,
                         ids=[f"{c[0]}-{i}" for i, c in enumerate(BEFORE)])
def test_static_is_bit_identical_to_before(name, overrides, num_envs, digest):
    assert _digest(name, overrides, num_envs=num_envs) == digest


def test_static_ignores_the_other_motion_fields():
    # kind static: velocity, path, points... are not read, and goals.motion static with
    # goals.appear off neither.
    noisy = {**_lm(kind="static", velocity=[0.5, 0.1], radius=0.9, agent=2,
                   points=[[0, 0], [1, 1]]),
             "formation__landmark_region_scale": 0.5}
    assert _digest("formation-circle", noisy, steps=30) == _digest("formation-circle", {},
                                                                   steps=30)
    goals = {"goals__motion__kind": "static", "goals__motion__velocity": [0.3, 0.0],
             "goals__appear__count": 0}
    assert _digest("nav3", goals, steps=30, num_envs=2) == _digest("nav3", {}, steps=30,
                                                                   num_envs=2)


# ------------------------------------------------------------------------------ the laws
def test_linear_law_bounces_inside_the_box_or_stops_at_its_edge():
    bounce = LandmarkMotion(kind="linear", velocity=(1.0, 0.0), margin=0.5)
    at = [landmark_position(bounce, np.zeros(2), t, 1.0) for t in (0.0, 0.25, 0.5, 1.0, 1.5,
                                                                    2.0, 2.75)]
    np.testing.assert_allclose(np.array(at)[:, 0], [0.0, 0.25, 0.5, 0.0, -0.5, 0.0, 0.25],
                               atol=1e-12)
    assert all(p[1] == 0.0 for p in at)
    stop = bounce.model_copy(update={"at_edge": "stop"})
    for t, x in ((0.25, 0.25), (0.5, 0.5), (3.0, 0.5)):
        assert landmark_position(stop, np.zeros(2), t, 1.0)[0] == pytest.approx(x, abs=1e-12)
    # Diagonal: always inside [-0.4, 0.4]^2 and reflected at each edge.
    diag = LandmarkMotion(kind="linear", velocity=(0.7, -0.3), margin=0.6)
    path = np.array([landmark_position(diag, np.array([0.1, 0.2]), t, 1.0)
                     for t in np.linspace(0, 20, 801)])
    assert np.abs(path).max() <= 0.4 + 1e-12
    speed = np.linalg.norm(np.diff(path, axis=0), axis=1) / (20 / 800)
    assert np.median(speed) == pytest.approx(math.hypot(0.7, 0.3), rel=1e-9)
    # An anchor outside the box starts at the box's nearest point.
    np.testing.assert_array_equal(landmark_position(diag, np.array([0.9, 0.0]), 0.0, 1.0),
                                  [0.4, 0.0])


def test_circular_law():
    m = LandmarkMotion(kind="circular", radius=0.3, period=8.0, phase=0.5)
    anchor = np.array([0.1, -0.2])
    for t in (0.0, 2.0, 5.0):
        ang = 0.5 + 2 * math.pi * t / 8.0
        np.testing.assert_allclose(landmark_position(m, anchor, t, 1.0),
                                   anchor + 0.3 * np.array([math.cos(ang), math.sin(ang)]),
                                   atol=1e-15)
    cw = m.model_copy(update={"clockwise": True, "centre": (0.0, 0.0)})
    np.testing.assert_allclose(landmark_position(cw, anchor, 2.0, 1.0),
                               0.3 * np.array([math.cos(0.5 - math.pi / 2),
                                               math.sin(0.5 - math.pi / 2)]), atol=1e-15)


# ------------------------------------------------------------------------- in the envs
def _snapshot(env, obs, rew) -> dict:
    return {"lm": env.landmarks.copy(), "targets": env.targets.copy(),
            "pos": env.world.agent_pos.copy(), "finished": env.finished.copy(), "obs": obs,
            "rew": rew}


def _run(env, steps: int, seed: int = 1, actions_seed: int = 0, leader_action=None):
    """Random actions; the state after reset and after every step (landmarks, targets,
    positions, finished flags, observations and rewards)."""
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(actions_seed)
    out = [_snapshot(env, obs, None)]
    for _ in range(steps):
        if not env.agents:
            break
        actions = {a: int(rng.integers(5)) for a in env.agents}
        if leader_action is not None:
            actions[env.possible_agents[env._core.leader_agent]] = leader_action
        obs, rew, *_ = env.step(actions)
        out.append(_snapshot(env, obs, rew))
    return out


def _same_obs(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(
        np.array_equal(a[n][k], b[n][k]) for n in a for k in a[n])


@pytest.mark.parametrize("at_edge", ["bounce", "stop"])
def test_zero_velocity_equals_static(at_edge):
    static = _run(pymunk_fair.parallel_env("formation-circle"), 25)
    still = _run(pymunk_fair.parallel_env(
        "formation-circle", **_lm(kind="linear", velocity=[0.0, 0.0], at_edge=at_edge)), 25)
    assert len(still) == len(static) == 26
    compared = 0
    for s, m in zip(static, still, strict=True):
        # The observations, rewards and physics too, until an agent of the static run
        # finishes (with moving targets nobody does, and a finished agent freezes).
        if s["finished"].any():
            break
        for key in ("lm", "targets", "pos"):
            np.testing.assert_array_equal(m[key], s[key])
        assert _same_obs(m["obs"], s["obs"])
        assert m["rew"] == s["rew"]
        compared += 1
    assert compared >= 20
    assert not any(m["finished"].any() for m in still)


@pytest.mark.parametrize("at_end", ["loop", "stop"])
def test_waypoint_path_passes_its_points_at_the_expected_times(at_end):
    # Segments 0.3, 0.4 and (closing) 0.5 at 0.1 per second with dt 0.1: the points at steps
    # 0, 30, 70 and (loop) back at the first at 120.
    start = [-0.2, -0.2]
    env = pymunk_fair.parallel_env("formation-circle", **{
        "formation__landmarks": [start], "episode__length": 130,
        **_lm(kind="waypoints", points=[[0.0, 0.0], [0.3, 0.0], [0.3, 0.4]], speed=0.1,
              at_end=at_end)})
    run = _run(env, 130)
    assert len(run) == 131
    lm0 = np.array([r["lm"][0] for r in run])
    want = {0: (-0.2, -0.2), 15: (-0.05, -0.2), 30: (0.1, -0.2), 50: (0.1, 0.0),
            70: (0.1, 0.2)}
    if at_end == "loop":
        want |= {95: (-0.05, 0.0), 120: (-0.2, -0.2), 125: (-0.15, -0.2)}
    else:
        want |= {95: (0.1, 0.2), 130: (0.1, 0.2)}
    for step, point in want.items():
        np.testing.assert_allclose(lm0[step], point, atol=1e-9, err_msg=f"step {step}")
    # The shape moves rigidly with landmark 0: every expected position keeps its offset.
    offsets = np.array([r["targets"] - r["lm"][0] for r in run])
    np.testing.assert_allclose(offsets, np.broadcast_to(offsets[0], offsets.shape), atol=1e-12)


@pytest.mark.parametrize("agent", [0, 2])
def test_leader_landmark_is_the_leader_agent_each_step(agent):
    over = {LM + "agent": agent}
    env = pymunk_fair.parallel_env("formation-circle-leader", **over)
    run = _run(env, 60)
    motion = env.scenario.formation.landmark_motion
    anchor = env.layout.landmark_anchor
    for t, r in enumerate(run):
        pos = r["pos"]
        np.testing.assert_array_equal(r["lm"][0], pos[agent])  # exactly: it is its position
        # ... which is on the leader's path at the step's time.
        np.testing.assert_allclose(pos[agent], landmark_position(motion, anchor, 0.1 * t, 1.0),
                                   atol=1e-9)
        assert len(r["targets"]) == 3  # the followers' slots only
        if r["rew"] is not None:
            assert r["rew"][env.possible_agents[agent]] == 0.0
    # The leader really moves (a quarter of its circle in 60 steps, at most 0.3 from the
    # start), and the ring follows it.
    travelled = np.linalg.norm(run[-1]["pos"][agent] - run[0]["pos"][agent])
    assert 0.3 < travelled < 0.6
    offsets = np.array([r["targets"] - r["lm"][0] for r in run])
    np.testing.assert_allclose(offsets, np.broadcast_to(offsets[0], offsets.shape), atol=1e-12)
    # The leader's action is ignored (only no-op is legal for it).
    assert env.action_masks[agent].tolist() == [1, 0, 0, 0, 0]
    other = _run(pymunk_fair.parallel_env("formation-circle-leader", **over), 60,
                 leader_action=3)
    for a, b in zip(run, other, strict=True):
        np.testing.assert_array_equal(a["pos"], b["pos"])
        assert _same_obs(a["obs"], b["obs"])


def test_leader_is_left_out_of_slots_assignment_and_metrics():
    env = pymunk_fair.parallel_env("formation-circle-leader", **{LM + "agent": 1})
    env.reset(seed=3)
    rng = np.random.default_rng(1)
    for _ in range(10):
        _, _, _, _, infos = env.step({a: int(rng.integers(5)) for a in env.agents})
        assert infos["agent_1"]["assigned_goal"] == -1
        followers = [infos[a]["assigned_goal"] for a in ("agent_0", "agent_2", "agent_3")]
        assert sorted(followers) == [0, 1, 2]
    m = env.episode_metrics()
    d = np.delete(env.path_length, 1)
    assert m["total_distance"] == pytest.approx(float(d.sum()), rel=1e-12)
    # The leader's ego slots are empty: relative goal 0, eta 1 (as a missing target).
    ego = env.obs_batch.ego[1, 4:].reshape(-1, 3)
    np.testing.assert_array_equal(ego, np.tile([0.0, 0.0, 1.0], (len(ego), 1)))


def _tracking_by_hand(pos: np.ndarray, targets: np.ndarray, agents) -> float:
    d = np.linalg.norm(pos[agents][:, None, :] - targets[None, :, :], axis=2)
    rows, cols = linear_sum_assignment(d)
    return float(d[rows, cols].mean())


@pytest.mark.parametrize(
    ("name", "overrides", "agents"),
    [("formation-circle-moving", {}, [0, 1, 2]),
     ("formation-circle-leader", {}, [1, 2, 3]),
     ("nav3", {"goals__count": 4, "goals__motion__kind": "linear",
               "goals__motion__velocity": [0.3, -0.2]}, [0, 1, 2])],
)
def test_tracking_error_is_the_min_sum_mean_distance(name, overrides, agents):
    env = pymunk_fair.parallel_env(name, **overrides)
    run = _run(env, 200)
    series = env.tracking_series()
    assert len(series) == len(run) == env.scenario.episode.length + 1
    for t, r in enumerate(run):
        want = _tracking_by_hand(r["pos"], r["targets"], agents)
        assert series[t] == pytest.approx(want, rel=1e-12)
        assert not r["finished"].any()  # moving targets: nobody finishes
    m = env.episode_metrics()
    assert m["tracking_error"] == pytest.approx(float(series.mean()), rel=1e-12)
    assert m["tracking_error_final"] == series[-1]
    assert 0.0 < series.min() and series.max() < 4.0


def test_moving_goals_follow_their_law_and_nobody_finishes():
    v = np.array([0.2, -0.1])
    env = pymunk_fair.parallel_env("nav3", **{"goals__motion__kind": "linear",
                                              "goals__motion__velocity": v.tolist(),
                                              "episode__length": 20})
    run = _run(env, 20)
    start = run[0]["targets"]
    lo, hi = -1.0 + env.scenario.goals.radius, 1.0 - env.scenario.goals.radius
    checked = 0
    for t, r in enumerate(run):
        raw = start + v * 0.1 * t
        if ((raw > lo) & (raw < hi)).all():  # not yet bounced
            np.testing.assert_allclose(r["targets"], raw, atol=1e-12)
            checked += 1
        assert not r["finished"].any()
    assert checked >= 10 and env.episode_metrics()["episode_step"] == 20


@pytest.mark.parametrize("assignment", ["fair", "optimal", "random", "none"])
def test_a_goal_that_appears_at_step_k_is_absent_before(assignment):
    k = 6
    env = pymunk_fair.parallel_env("nav3", **{
        "goals__count": 4, "goals__appear__count": 1, "goals__appear__steps": [k],
        "observation__sensing_radius": 5.0,  # every entity is in every graph once there
        "observation__ego_goals": 4,  # and every goal in the ego slots
        "reward__assignment": assignment, "obstacles__count": 0})
    env.reset(seed=2)
    late = env.targets[3].copy()
    rng = np.random.default_rng(0)
    for t in range(12):
        there = t >= k
        assert env.appeared.tolist() == [True, True, True, there]
        b = env.obs_batch
        goal_nodes = b.nodes[..., 8] == 1.0
        # Every agent's graph holds every goal that is there, and only those.
        assert (goal_nodes.sum(axis=1) == (4 if there else 3)).all(), t
        if not there:
            pos = env.world.agent_pos
            # Not in any node, ego slot or shown goal (relative positions of the late goal).
            rel = late[None, :] - pos  # (N, 2)
            for i in range(3):
                shown = np.concatenate([b.nodes[i, :, 0:2], b.nodes[i, :, 4:6],
                                        b.ego[i, 4:].reshape(-1, 3)[:, 0:2]])
                assert not np.isclose(shown, rel[i].astype(np.float32), atol=1e-6).all(
                    axis=1).any(), t
            assert 3 not in env.assigned.tolist()
            assert env.state()[15 + 6:15 + 8].tolist() == [0.0, 0.0]  # targets after 5N
        if not env.agents:
            break
        env.step({a: int(rng.integers(5)) for a in env.agents})


def test_appear_between_draws_the_steps_from_the_env_generator():
    over = {"goals__count": 5, "goals__appear__count": 2, "goals__appear__between": [2, 9]}
    steps = []
    for seed in (0, 0, 1, 2, 3):
        env = pymunk_fair.parallel_env("nav3", **over)
        env.reset(seed=seed)
        steps.append(env._core.appear_step[0].tolist())
    assert steps[0] == steps[1]  # the same seed, the same steps
    assert all(s[:3] == [0, 0, 0] and all(2 <= x <= 9 for x in s[3:]) for s in steps)
    assert len({tuple(s) for s in steps}) > 1


# ------------------------------------------------------------ determinism and the batch
@pytest.mark.parametrize("name", ["formation-circle-moving", "formation-circle-leader"])
def test_same_seed_same_run(name):
    a = _run(pymunk_fair.parallel_env(name), 40, seed=4)
    b = _run(pymunk_fair.parallel_env(name), 40, seed=4)
    c = _run(pymunk_fair.parallel_env(name), 40, seed=5)
    for x, y in zip(a, b, strict=True):
        for key in ("lm", "targets", "pos"):
            np.testing.assert_array_equal(x[key], y[key])
        assert _same_obs(x["obs"], y["obs"]) and x["rew"] == y["rew"]
    np.testing.assert_array_equal(pymunk_fair.parallel_env(name).reset(seed=4)[0]["agent_0"]["ego"],
                                  a[0]["obs"]["agent_0"]["ego"])
    assert not np.array_equal(a[0]["lm"], c[0]["lm"])


@pytest.mark.parametrize(
    ("scenario", "overrides"),
    [
        ("formation-circle", _lm(kind="linear", velocity=[0.4, 0.25], margin=0.3)),
        ("formation-circle", _lm(kind="linear", velocity=[-0.5, 0.2], at_edge="stop")),
        ("formation-circle", {**_lm(kind="waypoints", points=[[0, 0], [0.3, 0], [0.3, 0.3]],
                                    speed=0.3), "reward__assignment": "random"}),
        ("formation-line", _lm(kind="circular", radius=0.1, period=4.0)),
        ("formation-circle", {**_lm(kind="circular", clockwise=True),
                              "formation__phase": "turning"}),
        ("formation-circle-leader", {LM + "agent": 2, "reward__assignment": "random"}),
        ("formation-circle-leader", {LM + "path": "waypoints", LM + "points": [[0, 0], [0.4, 0]],
                                     LM + "at_end": "stop", "observation__mode": "flat"}),
        ("nav3", {"goals__motion__kind": "circular", "goals__motion__radius": 0.2}),
        ("nav3", {"goals__count": 5, "goals__appear__count": 2, "goals__appear__steps": [3, 8]}),
        ("nav3", {"goals__count": 5, "goals__appear__count": 2,
                  "goals__appear__between": [1, 20], "reward__assignment": "random"}),
        ("nav3", {"goals__count": 4, "goals__appear__count": 1, "goals__appear__steps": [5],
                  "goals__motion__kind": "linear", "goals__motion__velocity": [0.3, 0.1],
                  "episode__finish_on": "any_free_goal"}),
    ],
    ids=lambda v: v if isinstance(v, str) else ",".join(
        f"{k.split('__')[-1]}={v}" for k, v in v.items()),
)
def test_vector_env_equals_the_single_envs_with_motion_on(scenario, overrides):
    _assert_same_run(scenario, steps=60, num_envs=3, **overrides)


# ------------------------------------------------------------------------------ evaluation
class _Greedy:
    """Towards the first goal slot: the same action for the same observation row."""

    recurrent = False

    def begin_episodes(self, num_envs: int, n_agents: int) -> None:
        pass

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        rel = obs["ego"][:, 4:6]
        return np.where(np.abs(rel[:, 0]) > np.abs(rel[:, 1]),
                        np.where(rel[:, 0] > 0, 1, 2), np.where(rel[:, 1] > 0, 3, 4))


def test_evaluation_keeps_the_tracking_error_and_its_series():
    from agents.evaluate import eval_scenario, evaluate_policy, mean_series

    sc = load_scenario("formation-circle-moving", episode__length=15)
    res = evaluate_policy(_Greedy(), sc, episodes=3, seed=7, batch_envs=2)
    series = res["tracking_error_series"]
    assert len(series) == 16
    for key in ("tracking_median", "tracking_mean", "tracking_final_median"):
        assert key in res["summary"]
    # The same episodes by hand: episode k is its own env seeded seed + 1000 k.
    want = []
    ev = eval_scenario(sc)
    for k in range(3):
        env = pymunk_fair.parallel_env(ev)
        obs, _ = env.reset(seed=7 + 1000 * k)
        policy = _Greedy()
        while env.agents:
            flat = {key: np.stack([obs[a][key] for a in env.agents]) for key in obs["agent_0"]}
            acts = policy.act(flat)
            obs, *_ = env.step({a: int(x) for a, x in zip(env.agents, acts, strict=True)})
        assert res["episodes"][k]["tracking_error"] == env.episode_metrics()["tracking_error"]
        want.append(env.tracking_series())
    np.testing.assert_allclose(series, np.mean(want, axis=0), rtol=1e-12)
    # Static scenarios have neither.
    static = evaluate_policy(_Greedy(), load_scenario("formation-circle"), episodes=1)
    assert "tracking_error_series" not in static and "tracking_error" not in static[
        "episodes"][0]
    # Episodes of different lengths: the mean over those that reached each state.
    assert mean_series([np.array([1.0, 2.0, 3.0]), np.array([3.0, 4.0])]) == [2.0, 3.0, 3.0]


def test_subprocess_workers_pass_the_tracking_series_on():
    env = make_vector_env("formation-circle-moving", 2, seed=3, episode__length=8)
    sub = make_vector_env("formation-circle-moving", 2, seed=3, workers=2, episode__length=8)
    try:
        env.reset(), sub.reset()
        rng = np.random.default_rng(0)
        for _ in range(8):
            actions = rng.integers(0, 5, (2, env.n_agents))
            a, b = env.step(actions), sub.step(actions)
        assert a.ended.all() and b.ended.all()
        assert len(a.tracking_series) == len(b.tracking_series) == 2
        for x, y in zip(a.tracking_series, b.tracking_series, strict=True):
            assert len(x) == 9
            np.testing.assert_array_equal(x, y)
    finally:
        env.close()
        sub.close()
