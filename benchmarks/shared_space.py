"""Would many envs in one pymunk Space step faster than one Space per env? A measurement.

Usage::

    python benchmarks/shared_space.py --envs 8,32,128,1024 --scenario nav3

The env keeps one ``pymunk.Space`` per env, so a batched step calls pymunk (set records,
step, get records) once per env and substep. This script builds the bodies of B episode
layouts two ways and times the physics part of an env step only (``world.substeps`` substeps,
forces written and positions and velocities read through ``pymunk.batch`` at every substep):

- ``separate``: B spaces, as the env does;
- ``shared``: one space holding all B layouts, env k shifted by ``k * spacing`` along x so
  that no two envs ever touch, stepped with one call and read with one batch call.

It prints µs per env step for both and their ratio, and how far the shared space's agent
positions drift from the separate spaces' after ``--steps`` env steps (in world units: the
shift changes the floating-point rounding, and contacts are solved in another order, so the
trajectories are not bit for bit the same).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import pymunk
import pymunk.batch as pb

from pymunk_fair.placement import place
from pymunk_fair.scenario import load_scenario
from pymunk_fair.world import World

_FIELDS_GET = pb.BodyFields.POSITION | pb.BodyFields.VELOCITY
_FIELDS_SET = pb.BodyFields.FORCE


def _space(world: World) -> pymunk.Space:
    space = pymunk.Space(threaded=False)
    space.iterations = 10
    space.collision_slop = 0.02 * min(world.agent_radius, world._smallest_obstacle)
    space.damping = world._space_damping
    return space


def _fill(space: pymunk.Space, world: World, layout, shift: float) -> list[pymunk.Body]:
    """The agents (with the same random start velocities), static obstacles and walls of one
    layout, shifted by ``shift`` along x."""
    r = world.agent_radius
    moment = pymunk.moment_for_circle(world.agent_mass, 0.0, r)
    bodies = []
    for x, y in np.asarray(layout.agents).tolist():
        body = pymunk.Body(world.agent_mass, moment)
        body.position = (x + shift, y)
        space.add(body, pymunk.Circle(body, r))
        bodies.append(body)
    for (x, y), rad in zip(np.asarray(layout.obstacles).tolist(), world.obstacle_radius.tolist(),
                           strict=True):
        space.add(pymunk.Circle(space.static_body, rad, (x + shift, y)))
    for a, b, t in zip(np.asarray(layout.wall_starts).tolist(), np.asarray(layout.wall_ends).tolist(),
                       np.asarray(layout.wall_thickness).tolist(), strict=True):
        space.add(pymunk.Segment(space.static_body, (a[0] + shift, a[1]), (b[0] + shift, b[1]),
                                 t / 2.0))
    return bodies


def _records(space: pymunk.Space, fields: pb.BodyFields, n: int) -> tuple[pb.Buffer, np.ndarray]:
    """A batch buffer over numpy storage for every record the space iterates (its ``n``
    agents come first), with one spare record so that pymunk never grows (reallocates) it."""
    ids = pb.Buffer()
    pb.get_space_bodies(space, pb.BodyFields.BODY_ID, ids)
    count = len(np.frombuffer(ids.int_buf(), dtype=np.uintp))
    assert count >= n
    stride = pb.get_body_layout(fields).float_stride
    storage = np.zeros((count + 1) * stride)
    buf = pb.Buffer()
    buf.set_float_buf(storage)
    return buf, storage[: count * stride].reshape(count, stride)


def run(spaces: list[pymunk.Space], n_bodies: list[int], steps: int, substeps: int, h: float,
        forces: np.ndarray) -> tuple[float, list[np.ndarray]]:
    """Step every space ``steps`` env steps; seconds (CPU) and the final records per space."""
    io = [(_records(s, _FIELDS_SET, n), _records(s, _FIELDS_GET, n))
          for s, n in zip(spaces, n_bodies, strict=True)]
    start = time.process_time()
    for t in range(steps):
        for s, ((set_buf, set_rec), (get_buf, _)) in zip(spaces, io, strict=True):
            f = forces[t % len(forces)]
            for _ in range(substeps):
                set_rec[: len(f)] = f
                pb.set_space_bodies(s, _FIELDS_SET, set_buf)
                s.step(h)
                get_buf.clear()
                pb.get_space_bodies(s, _FIELDS_GET, get_buf)
    elapsed = time.process_time() - start
    return elapsed, [get_rec[:n].copy() for n, (_, (_, get_rec)) in zip(n_bodies, io,
                                                                         strict=True)]


def compare(scenario: str, b: int, steps: int, spacing: float, repeats: int, seed: int) -> dict:
    sc = load_scenario(scenario)
    world = World(sc)
    rng = np.random.default_rng(seed)
    layouts = [place(sc, rng) for _ in range(b)]
    n = sc.n_agents
    # One force sequence, the same for every env (a pushed random walk that makes contacts).
    forces = rng.uniform(-1.0, 1.0, (50, n, 2)) * sc.world.force * sc.agents.mass
    forces *= world.force_gain
    timings = {"separate": [], "shared": []}
    drift = 0.0
    for _ in range(repeats):
        separate = [_space(world) for _ in range(b)]
        for s, lay in zip(separate, layouts, strict=True):
            _fill(s, world, lay, 0.0)
        t_sep, rec_sep = run(separate, [n] * b, steps, world.substeps, world.h, forces[:, :n])
        shared = _space(world)
        for k, lay in enumerate(layouts):
            _fill(shared, world, lay, k * spacing)
        t_sh, rec_sh = run([shared], [n * b], steps, world.substeps, world.h,
                           np.tile(forces[:, :n], (1, b, 1)))  # env k gets env 0's forces
        timings["separate"].append(t_sep)
        timings["shared"].append(t_sh)
        got = rec_sh[0][:, 0:2].reshape(b, n, 2) - (np.arange(b) * spacing)[:, None, None] * [1, 0]
        want = np.stack([r[:, 0:2] for r in rec_sep])
        drift = max(drift, float(np.abs(got - want).max()))
    per = {k: statistics.median(v) / (steps * b) * 1e6 for k, v in timings.items()}
    return {"separate_us": per["separate"], "shared_us": per["shared"],
            "speedup": per["separate"] / per["shared"], "drift": drift}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="nav3")
    parser.add_argument("--envs", default="8,32,128,1024")
    parser.add_argument("--env-steps", type=int, default=8000, help="env steps per measurement")
    parser.add_argument("--spacing", type=float, default=10.0,
                        help="x shift between envs (world units; larger than the arena)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    print(f"physics of one env step ({args.scenario}), µs per env step, median of {args.repeats}")
    print("| envs | separate spaces | one shared space | separate / shared | position drift |")
    print("|---|---|---|---|---|")
    for b in (int(x) for x in args.envs.split(",")):
        steps = max(5, args.env_steps // b)
        r = compare(args.scenario, b, steps, args.spacing, args.repeats, args.seed)
        print(f"| {b} | {r['separate_us']:.1f} | {r['shared_us']:.1f} | {r['speedup']:.2f}x "
              f"| {r['drift']:.1e} |")


if __name__ == "__main__":
    main()
