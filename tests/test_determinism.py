"""Same seed and actions give bit-identical trajectories, also across separate processes."""

import hashlib
import subprocess
import sys

import numpy as np

import pymunk_fair

_DIGEST_SCRIPT = r"""
import hashlib, sys
import numpy as np
import pymunk_fair

def feed(h, value):
    if isinstance(value, dict):
        for k in sorted(value):
            h.update(str(k).encode())
            feed(h, value[k])
    elif isinstance(value, np.ndarray):
        h.update(str(value.dtype).encode()); h.update(value.tobytes())
    else:
        h.update(repr(value).encode())

def digest(name, steps, seed):
    env = pymunk_fair.parallel_env(name)
    rng = np.random.default_rng(seed)
    h = hashlib.sha256()
    obs, infos = env.reset(seed=seed)
    feed(h, obs); feed(h, infos)
    for _ in range(steps):
        if not env.agents:
            obs, infos = env.reset()
            feed(h, obs); feed(h, infos)
            continue
        actions = {a: int(rng.integers(5)) for a in env.agents}
        for part in env.step(actions):
            feed(h, part)
        feed(h, env.state())
    return h.hexdigest()

print(digest(sys.argv[1], int(sys.argv[2]), int(sys.argv[3])))
"""


def _digest_in_subprocess(name: str, steps: int, seed: int) -> str:
    out = subprocess.run(
        [sys.executable, "-c", _DIGEST_SCRIPT, name, str(steps), str(seed)],
        check=True,
        capture_output=True,
        text=True,
    )
    return out.stdout.strip()


def test_thousand_steps_bit_identical_in_two_processes():
    for name in ("nav3-walls", "nav10"):
        a = _digest_in_subprocess(name, 1000, 7)
        b = _digest_in_subprocess(name, 1000, 7)
        assert len(a) == 64
        assert a == b
    # And the digest really depends on the seed (the check can fail).
    assert _digest_in_subprocess("nav3-walls", 50, 8) != _digest_in_subprocess("nav3-walls", 50, 7)


def test_same_seed_same_episode_in_process():
    def run(seed):
        env = pymunk_fair.parallel_env("formation-arrow")
        env.reset(seed=seed)
        rng = np.random.default_rng(0)
        trace = []
        while env.agents:
            obs, rew, *_ = env.step({a: int(rng.integers(5)) for a in env.agents})
            trace.append(env.world.agent_pos.copy())
        return np.stack(trace)

    np.testing.assert_array_equal(run(3), run(3))
    assert not np.array_equal(run(3), run(4))


def test_reset_without_seed_continues_the_stream():
    env = pymunk_fair.parallel_env("nav3")
    first, _ = env.reset(seed=1)
    second, _ = env.reset()
    env2 = pymunk_fair.parallel_env("nav3")
    env2.reset(seed=1)
    again, _ = env2.reset()
    assert not np.array_equal(first["agent_0"]["ego"], second["agent_0"]["ego"])
    np.testing.assert_array_equal(second["agent_0"]["ego"], again["agent_0"]["ego"])
    assert hashlib.sha256(second["agent_0"]["nodes"].tobytes()).digest() == hashlib.sha256(
        again["agent_0"]["nodes"].tobytes()
    ).digest()
