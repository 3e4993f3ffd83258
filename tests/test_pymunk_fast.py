"""pymunk_fair._pymunk_fast: the fast path (pymunk internals) and the public path
(``pymunk.batch`` and ``Space.step``) give the same records, positions and velocities, and
the public path is taken wherever the fast one does not apply."""

import numpy as np
import pymunk
import pymunk.batch as pb
import pytest

from pymunk_fair import _pymunk_fast
from pymunk_fair.core import Core
from pymunk_fair.scenario import load_scenario

# Bundled scenarios and variants that take every branch of the physics step: free agents,
# walls, a formation, moving obstacles (with walls: the wall guard) and frozen agents.
CASES = [
    ("nav3", {}),
    ("nav5-walls", {}),
    ("formation-circle", {}),
    ("nav3", {"obstacles.motion": {"kind": "circular", "radius": 0.3, "period": 3.0}}),
    ("nav5-walls", {"obstacles.motion": {"kind": "linear", "velocity": [0.4, 0.1]}}),
]


def _run(name: str, overrides: dict, fast: bool, monkeypatch, steps: int = 150) -> list:
    """Every step's records, positions, velocities, path lengths and obstacle positions of
    a core with 3 envs on the fast (True) or the public path."""
    monkeypatch.setattr(_pymunk_fast, "FAST", fast)
    core = Core(load_scenario(name, **overrides), num_envs=3)
    for k in range(3):
        core.reset_env(k, np.random.default_rng(100 + k))
    assert all(w._records.fast == fast for w in core.worlds)
    rng = np.random.default_rng(5)
    seen = []
    for step in range(steps):
        if step == steps // 3:
            # Freeze an agent (as on arrival): the record order changes, the bank gathers.
            core.worlds[1].freeze(0)
            core.finished[1, 0] = True
            core.any_finished = True
        actions = rng.integers(0, 5, (3, core.n_agents))
        core.step(core.force_table[np.where(core.finished, 0, actions)])
        seen.append((
            np.stack([w._records.get_records.copy() for w in core.worlds]),
            core.pos.copy(), core.vel.copy(), core.path_length.copy(),
            np.stack([w.obstacle_pos for w in core.worlds]),
            core.finished.copy(),
        ))
    return seen


@pytest.mark.skipif(not _pymunk_fast.FAST,
                    reason=f"pymunk {pymunk.version} has no fast path (public path only)")
@pytest.mark.parametrize("name, overrides", CASES)
def test_fast_and_public_paths_give_the_same_states(name, overrides, monkeypatch):
    fast = _run(name, overrides, True, monkeypatch)
    public = _run(name, overrides, False, monkeypatch)
    assert len(fast) == len(public) == 150
    for step, (a, b) in enumerate(zip(fast, public, strict=True)):
        for what, x, y in zip(("records", "pos", "vel", "path length", "obstacles",
                               "finished"), a, b, strict=True):
            np.testing.assert_array_equal(x, y, err_msg=f"{name} {overrides}: {what} at {step}")
    # The run did something: agents moved.
    assert np.abs(fast[-1][1] - fast[0][1]).max() > 0.1


@pytest.mark.parametrize("name, overrides", CASES[:2])
def test_the_public_path_runs_the_step(name, overrides, monkeypatch):
    # On any pymunk, the public path alone gives a sensible step (agents move, stay finite).
    public = _run(name, overrides, False, monkeypatch, steps=40)
    pos = np.stack([p for _, p, *_ in public])
    assert np.isfinite(pos).all() and np.abs(pos[-1] - pos[0]).max() > 0.1


def test_the_fast_path_is_only_for_known_versions(monkeypatch):
    monkeypatch.setattr(pymunk, "version", "7.99.0")
    assert _pymunk_fast._load_internals() is None
    monkeypatch.setattr(pymunk, "version", _pymunk_fast.FAST_VERSIONS[0])
    monkeypatch.setenv(_pymunk_fast.PUBLIC_ENV, "1")
    assert _pymunk_fast._load_internals() is None


def test_record_layouts_match_pymunk():
    # The strides and packing order the world's column indices assume (px, py, vx, vy and
    # vx, vy, fx, fy), read back from pymunk itself.
    space = pymunk.Space()
    body = pymunk.Body(1.0, 1.0)
    body.position, body.velocity, body.force = (1.0, 2.0), (3.0, 4.0), (5.0, 6.0)
    space.add(body, pymunk.Circle(body, 0.1))
    for fields, want in ((_pymunk_fast.GET, [1, 2, 3, 4]), (_pymunk_fast.SET, [3, 4, 5, 6]),
                         (_pymunk_fast.SET_FORCE, [5, 6])):
        buf = pb.Buffer()
        pb.get_space_bodies(space, fields, buf)
        assert list(memoryview(buf.float_buf()).cast("d")) == want
        assert _pymunk_fast.float_stride(fields) == len(want)


@pytest.mark.parametrize("fast", [True, False])
def test_records_round_trip_through_a_space(fast, monkeypatch):
    if fast and not _pymunk_fast.FAST:
        pytest.skip(f"pymunk {pymunk.version} has no fast path")
    monkeypatch.setattr(_pymunk_fast, "FAST", fast)
    space = pymunk.Space()
    bodies = [pymunk.Body(1.0, 1.0) for _ in range(3)]
    for k, body in enumerate(bodies):
        body.position = (float(k), 0.0)
        space.add(body, pymunk.Circle(body, 0.1))
    records = _pymunk_fast.SpaceRecords(space, 3)
    records.set_records[:] = [[1.0, 0.0, 0.0, 0.0], [0.0, 2.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]]
    _pymunk_fast.substep_spaces([records], [True], 0.5)
    np.testing.assert_array_equal(
        records.get_records,
        [[0.5, 0.0, 1.0, 0.0], [1.0, 1.0, 0.0, 2.0], [2.0, 0.0, 0.0, 0.0]])
    # Forces only: the velocities pymunk holds stay (Chipmunk moves a body with the velocity
    # it had, then applies the force).
    records.force_records[:] = [[2.0, 0.0], [0.0, 0.0], [0.0, 0.0]]
    _pymunk_fast.substep_spaces([records], [False], 0.5)
    np.testing.assert_array_equal(records.get_records[0], [1.0, 0.0, 2.0, 0.0])
    np.testing.assert_array_equal(records.get_records[1], [1.0, 2.0, 0.0, 2.0])
