"""Rendering speed: frames/s of ``env.render()`` in rgb_array mode (default 700x700).

Three numbers per scenario, best of ``--repeats``:

* render: ``env.render()`` alone, on states of a random-policy episode (trails full);
* step+render: one env step and one frame, as ``record_video`` runs;
* mp4: frames/s of writing those frames to an .mp4 (H.264, imageio-ffmpeg), encoding only.

    python benchmarks/render_speed.py                     # nav3, nav10-walls, formation-circle
    python benchmarks/render_speed.py --scenarios nav5 --set render.show_edges=true
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

import pymunk_fair
from pymunk_fair.scenario import load_scenario, parse_set_option
from pymunk_fair.video import VideoWriter, random_policy


def measure(name: str, overrides: dict, frames: int, repeats: int, seed: int) -> dict:
    sc = load_scenario(name, **overrides)
    # Long episodes so that a measurement never stops at an episode end.
    sc = sc.override(**{"episode.length": max(sc.episode.length, frames + 1)})
    env = pymunk_fair.parallel_env(sc, render_mode="rgb_array")
    policy = random_policy(env, seed)
    best_render = best_step = best_mp4 = 0.0
    for _ in range(repeats):
        obs, _ = env.reset(seed=seed)
        env.render()
        shots = []
        t0 = time.perf_counter()
        for _ in range(frames):
            obs, *_ = env.step(policy(obs))
            shots.append(env.render())
        best_step = max(best_step, frames / (time.perf_counter() - t0))
        t0 = time.perf_counter()
        for _ in range(frames):
            env.render()
        best_render = max(best_render, frames / (time.perf_counter() - t0))
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            with VideoWriter(Path(tmp) / "a.mp4", fps=sc.render.fps) as w:
                for f in shots:
                    w.append(f)
            best_mp4 = max(best_mp4, frames / (time.perf_counter() - t0))
    env.close()
    return {
        "scenario": name,
        "size": f"{sc.render.width}x{sc.render.height}",
        "agents": sc.n_agents,
        "render_fps": round(best_render, 1),
        "step_render_fps": round(best_step, 1),
        "mp4_fps": round(best_mp4, 1),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenarios", default="nav3,nav10-walls,formation-circle")
    p.add_argument("--frames", type=int, default=200)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--set", dest="sets", action="append", default=[],
                   help="Scenario override, e.g. render.width=1080")
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args()
    overrides = dict(parse_set_option(s) for s in args.sets)
    rows = [measure(n.strip(), overrides, args.frames, args.repeats, args.seed)
            for n in args.scenarios.split(",") if n.strip()]
    print(f"# {platform.processor() or platform.machine()}, python {platform.python_version()},"
          f" numpy {np.__version__}")
    print(f"{'scenario':20s} {'size':>9s} {'N':>3s} {'render f/s':>11s} {'step+render':>12s}"
          f" {'mp4 f/s':>8s}")
    for r in rows:
        print(f"{r['scenario']:20s} {r['size']:>9s} {r['agents']:3d} {r['render_fps']:11.0f}"
              f" {r['step_render_fps']:12.0f} {r['mp4_fps']:8.0f}")
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
