"""Would a compiled kernel make the observations faster? The single env's graph build in numba.

Usage::

    pip install -e '.[bench]'      # numba, with the other benchmark tools
    python benchmarks/numba_observation.py --scenarios nav3,nav10,nav3-walls

The largest part of a single-env step is :meth:`ObservationBuilder.build
<pymunk_fair.observation.ObservationBuilder.build>` (the ego vectors and padded graphs of
every agent, in numpy). This script writes the same computation as one numba kernel with a
loop per agent, for navigation scenarios with at least ``ego_goals`` goals and one env. It
plays random-action episodes, checks at every step that the kernel's observations equal the
env's bit for bit, and times both on the recorded states (median µs per build). It also
reports the kernel's first-call compile time. The kernel is a measurement, not part of the
package: the env computes its observations with numpy only.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

try:
    import numba
except ImportError as exc:  # pragma: no cover - optional
    raise SystemExit(f"this benchmark needs numba ({exc}); pip install -e '.[bench]'") from None

from pymunk_fair.env import FairNavEnv
from pymunk_fair.scenario import load_scenario


@numba.njit(cache=False)
def _build(dist, pos, vel, held, table, targets_eta, segment_points, radius, k, m, e, g0, g,
           w0, n_walls, max_edges, nearest_free, receiver_row):
    """One env's observations; the same operations as ObservationBuilder.build (B = 1,
    goal nodes are the targets, every ego slot holds a target)."""
    n = pos.shape[0]
    f_dim = table.shape[1]
    # Occupancy eta of every target: 1 - nearest agent distance, at least 0; held: 1.
    eta = np.empty(g)
    for j in range(g):
        lo = dist[0, g0 + j]
        for i in range(1, n):
            d = dist[i, g0 + j]
            if d < lo:
                lo = d
        v = 1.0 - lo
        eta[j] = v if v > 0.0 else 0.0
    any_held = False
    occupied = np.zeros(g, dtype=np.bool_)
    for i in range(n):
        if held[i] >= 0:
            any_held = True
            occupied[held[i]] = True
    for j in range(g):
        if occupied[j]:
            eta[j] = 1.0
    # Goal slots: stable order of the target distances, a request (nearest free target)
    # first when needed, a held target before everything.
    slots = np.empty((n, k), dtype=np.int64)
    key = np.empty(g)
    for i in range(n):
        for j in range(g):
            key[j] = dist[i, g0 + j]
        if any_held:
            best = np.inf
            best_j = -1
            for j in range(g):
                if not occupied[j] and dist[i, g0 + j] < best:
                    best = dist[i, g0 + j]
                    best_j = j
            if best_j >= 0 and (nearest_free or best >= radius):
                key[best_j] = -1.0
            if held[i] >= 0:
                key[held[i]] = -2.0
        order = np.argsort(key, kind="mergesort")
        for s in range(k):
            slots[i, s] = order[s]
    for j in range(g):
        targets_eta[j, 2] = eta[j]
    # Entity table rows of this step: agents, goal eta, walls as seen by each agent.
    for i in range(n):
        table[i, 0] = pos[i, 0]
        table[i, 1] = pos[i, 1]
        table[i, 2] = vel[i, 0]
        table[i, 3] = vel[i, 1]
        first = slots[i, 0]
        table[i, 4] = targets_eta[first, 0]
        table[i, 5] = targets_eta[first, 1]
        table[i, 6] = targets_eta[first, 2]
    for j in range(g):
        table[g0 + j, 6] = eta[j]
    for i in range(n):
        for w in range(n_walls):
            row = w0 + i * n_walls + w
            table[row, 0] = segment_points[i, w, 0]
            table[row, 1] = segment_points[i, w, 1]
            table[row, 4] = segment_points[i, w, 0]
            table[row, 5] = segment_points[i, w, 1]
    ego = np.empty((n, 4 + 3 * k), dtype=np.float32)
    for i in range(n):
        ego[i, 0] = pos[i, 0]
        ego[i, 1] = pos[i, 1]
        ego[i, 2] = vel[i, 0]
        ego[i, 3] = vel[i, 1]
        for s in range(k):
            t = slots[i, s]
            ego[i, 4 + 3 * s] = targets_eta[t, 0] - pos[i, 0]
            ego[i, 5 + 3 * s] = targets_eta[t, 1] - pos[i, 1]
            ego[i, 6 + 3 * s] = targets_eta[t, 2] - 0.0
    # Node lists: ego first, then entities in range by distance (stable).
    nodes = np.zeros((n, m, f_dim), dtype=np.float32)
    node_mask = np.zeros((n, m), dtype=np.int8)
    node_entity = np.full((n, m), -1, dtype=np.int64)
    edge_index = np.zeros((n, 2, max_edges), dtype=np.int64)
    edge_attr = np.zeros((n, max_edges, 1), dtype=np.float32)
    edge_mask = np.zeros((n, max_edges), dtype=np.int8)
    ekey = np.empty(e)
    sender = np.empty(m, dtype=np.int64)
    sub = np.zeros(f_dim)
    for i in range(n):
        count = 0
        for c in range(e):
            d = dist[i, c]
            if d < radius:
                ekey[c] = d
                count += 1
            else:
                ekey[c] = np.inf
        ekey[i] = -1.0
        order = np.argsort(ekey, kind="mergesort")
        sub[0] = pos[i, 0]
        sub[1] = pos[i, 1]
        sub[2] = vel[i, 0]
        sub[3] = vel[i, 1]
        sub[4] = pos[i, 0]
        sub[5] = pos[i, 1]
        for a in range(count):
            ent = order[a]
            node_mask[i, a] = 1
            node_entity[i, a] = ent
            row = ent + i * n_walls if ent >= w0 else ent
            for c in range(f_dim):
                nodes[i, a, c] = table[row, c] - sub[c]
            sender[a] = ent
        # Edges a -> b: b an agent node, a within the sensing radius of b (not b itself).
        n_edges = 0
        for a in range(count):
            for b in range(count):
                r = receiver_row[sender[b]]
                if r >= n or r == sender[a]:
                    continue
                d = dist[r, sender[a]]
                if d < radius:
                    edge_index[i, 0, n_edges] = a
                    edge_index[i, 1, n_edges] = b
                    edge_attr[i, n_edges, 0] = d
                    n_edges += 1
        for s in range(n_edges):
            edge_mask[i, s] = 1
    return ego, nodes, node_mask, edge_index, edge_attr, edge_mask, node_entity, slots, eta


def _kernel_args(env: FairNavEnv):
    core = env._core
    bld = core.builder
    return (bld.dist[0].copy(), core.pos[0].copy(), core.vel[0].copy(), core.held[0].copy(),
            bld._table[0].copy(), bld._targets_eta[0].copy(), bld.segment_points[0].copy(),
            float(bld.radius), bld.k,
            bld.max_nodes, bld.n_entities, bld.g0, bld.n_targets, bld.w0, bld.n_walls,
            bld.max_edges, bool(bld.nearest_free), bld._receiver_row)


def measure(name: str, steps: int, repeats: int, seed: int) -> dict[str, float]:
    sc = load_scenario(name)
    env = FairNavEnv(sc)
    env.reset(seed=seed)
    bld = env._core.builder
    if not bld.goal_nodes_are_targets or bld.n_targets < bld.k:
        raise SystemExit(f"{name}: the kernel covers navigation with at least ego_goals goals")
    fields = ("ego", "nodes", "node_mask", "edge_index", "edge_attr", "edge_mask",
              "node_entity", "goal_slots", "eta")
    start = time.perf_counter()
    _build(*_kernel_args(env))
    compile_s = time.perf_counter() - start
    rng = np.random.default_rng(seed)
    states = []
    for _ in range(steps):
        if not env.agents:
            env.reset(seed=int(rng.integers(1 << 30)))
        env.step({a: int(rng.integers(5)) for a in env.agents})
        if not env.agents:
            continue
        args = _kernel_args(env)
        want = env._core.observe()
        got = _build(*args)
        for key, value in zip(fields, got, strict=True):
            ref = getattr(want, key)[0]
            if not np.array_equal(ref, value.reshape(ref.shape)):
                raise SystemExit(f"{name}: kernel's {key} differs from the env's")
        states.append(args)
    core = env._core
    timings = {"numpy": [], "numba": []}
    for _ in range(repeats):
        t0 = time.process_time()
        for args in states:  # the env's build from the same state (it reads the builder)
            core.builder.dist[0] = args[0]
            core.builder.segment_points[0] = args[6]
            core.builder.build(args[1][None], args[2][None], args[3][None])
        t1 = time.process_time()
        for args in states:
            _build(*args)
        t2 = time.process_time()
        timings["numpy"].append((t1 - t0) / len(states) * 1e6)
        timings["numba"].append((t2 - t1) / len(states) * 1e6)
    out = {k: statistics.median(v) for k, v in timings.items()}
    out["compile_s"] = compile_s
    out["states"] = len(states)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", default="nav3,nav10,nav3-walls")
    parser.add_argument("--steps", type=int, default=2000, help="env steps recorded")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    print(f"numba {numba.__version__}; observations equal bit for bit at every recorded step")
    print("| scenario | numpy build µs | numba kernel µs | numpy / numba | first call (compile) s |")
    print("|---|---|---|---|---|")
    for name in args.scenarios.split(","):
        r = measure(name, args.steps, args.repeats, args.seed)
        print(f"| {name} | {r['numpy']:.1f} | {r['numba']:.1f} | {r['numpy'] / r['numba']:.1f}x "
              f"| {r['compile_s']:.1f} |")


if __name__ == "__main__":
    main()
