"""Videos (mp4, gif), the recording wrapper, the trajectory figure and `pymunk-fair render`."""


import imageio.v3 as iio
import imageio_ffmpeg
import numpy as np
import pytest
from cli_server import run_cli

import pymunk_fair
from agents.shipped import shipped_model_names
from pymunk_fair.video import VideoWriter


def _decode(path):
    """(frame count, (width, height)) of a video, read back from the file."""
    if str(path).endswith(".mp4"):
        frames = imageio_ffmpeg.read_frames(str(path))
        meta = next(frames)
        return sum(1 for _ in frames), tuple(meta["size"])
    stack = iio.imread(path, index=None, plugin="pillow")
    return stack.shape[0], (stack.shape[2], stack.shape[1])


def _cli(*args, cwd=None):
    return run_cli(*args, cwd=cwd, timeout=300)


# ------------------------------------------------------------------------------------ videos
@pytest.mark.parametrize("suffix", [".mp4", ".gif"])
def test_25_steps_decode_back_at_full_size(tmp_path, suffix):
    env = pymunk_fair.parallel_env("nav5", render_mode="rgb_array")
    path = tmp_path / f"nav5{suffix}"
    n = pymunk_fair.record_video(env, None, path, seed=3, max_steps=25)
    assert n == 26  # the reset frame and one per step
    assert _decode(path) == (26, (700, 700))  # never resized to a multiple of 16


@pytest.mark.parametrize("size", [(640, 360), (351, 201)])
@pytest.mark.parametrize("suffix", [".mp4", ".gif"])
def test_non_square_and_odd_sizes(tmp_path, size, suffix):
    w, h = size
    env = pymunk_fair.parallel_env("nav3", render_mode="rgb_array",
                                   render__width=w, render__height=h)
    path = tmp_path / f"v{suffix}"
    n = pymunk_fair.record_video(env, None, path, seed=0, max_steps=6, fps=5)
    assert _decode(path) == (n, (w, h)) and n == 7


def test_mp4_frames_match_the_rendered_frames(tmp_path):
    env = pymunk_fair.parallel_env("nav3", render_mode="rgb_array")
    frames = []
    pymunk_fair.record_video(env, None, tmp_path / "a.mp4", seed=0, max_steps=3,
                             on_step=lambda e, ep, t: frames.append(e.render()))
    decoded = iio.imread(tmp_path / "a.mp4", index=None)
    assert decoded.shape == (4, 700, 700, 3)
    # Lossy, but close: H.264 at crf 20 on flat drawings.
    assert np.abs(decoded.astype(int) - np.stack(frames)).mean() < 3.0


def test_gif_keeps_the_colours(tmp_path):
    env = pymunk_fair.parallel_env("nav7-walls", render_mode="rgb_array",
                                   render__width=300, render__height=300)
    frames = []
    pymunk_fair.record_video(env, None, tmp_path / "a.gif", seed=0, max_steps=10,
                             on_step=lambda e, ep, t: frames.append(e.render()))
    decoded = iio.imread(tmp_path / "a.gif", index=None, plugin="pillow")[..., :3]
    assert decoded.shape == (11, 300, 300, 3)
    exact = (decoded == np.stack(frames)).all(axis=3).mean()
    assert exact > 0.97  # flat colours exact: no tinted background, no dithering noise
    assert np.abs(decoded.astype(int) - np.stack(frames)).max() < 40


def test_several_episodes_and_early_ends(tmp_path):
    env = pymunk_fair.parallel_env("formation-line", render_mode="rgb_array")
    steps = []
    n = pymunk_fair.record_video(env, pymunk_fair.greedy_policy(env), tmp_path / "f.gif",
                                 episodes=2, seed=0, hold_last_s=1.0,
                                 on_step=lambda e, ep, t: steps.append((ep, t)))
    ends = [max(t for ep, t in steps if ep == k) for k in (0, 1)]
    assert n == len(steps) == sum(ends) + 2
    assert _decode(tmp_path / "f.gif")[0] <= n  # pillow may merge identical frames


def test_record_video_needs_rgb_array(tmp_path):
    with pytest.raises(ValueError, match="render_mode='rgb_array'"):
        pymunk_fair.record_video(pymunk_fair.parallel_env("nav3"), None, tmp_path / "a.mp4")
    env = pymunk_fair.parallel_env("nav3", render_mode="rgb_array")
    with pytest.raises(ValueError, match=r"\.mp4 or \.gif"):
        pymunk_fair.record_video(env, None, tmp_path / "a.avi")


def test_writer_refuses_mixed_sizes(tmp_path):
    with VideoWriter(tmp_path / "a.gif", fps=10) as w:
        w.append(np.zeros((20, 30, 3), np.uint8))
        with pytest.raises(ValueError, match="frame of 31x20"):
            w.append(np.zeros((20, 31, 3), np.uint8))


def test_record_episodes_wrapper(tmp_path):
    env = pymunk_fair.RecordEpisodes(
        pymunk_fair.parallel_env("nav3", render_mode="rgb_array", episode__length=5),
        tmp_path / "videos", episode_trigger=lambda k: k != 1,
    )
    policy = pymunk_fair.random_policy(env, seed=0)
    for k in range(3):
        obs, _ = env.reset(seed=k)
        while env.agents:
            obs, *_ = env.step(policy(obs))
    env.close()
    names = [p.name for p in env.videos]
    assert names == ["nav3-episode-0000.mp4", "nav3-episode-0002.mp4"]
    for p in env.videos:
        assert _decode(p) == (6, (700, 700))
    with pytest.raises(ValueError, match="render_mode"):
        pymunk_fair.RecordEpisodes(pymunk_fair.parallel_env("nav3"), tmp_path)


def test_random_policy_respects_the_action_mask():
    env = pymunk_fair.parallel_env("nav3", agents={"points": [[0, 0], [0.5, 0.5], [-0.5, 0.5]]},
                                   goals={"points": [[0, 0], [0.9, -0.9], [-0.9, -0.9]]},
                                   episode__finish_on="any_free_goal")
    obs, _ = env.reset(seed=0)
    obs, *_ = env.step({a: 0 for a in env.agents})  # agent_0 sat on a goal: finished
    assert obs["agent_0"]["action_mask"].tolist() == [1, 0, 0, 0, 0]
    policy = pymunk_fair.random_policy(env, seed=1)
    seen = {policy(obs)["agent_0"] for _ in range(20)}
    assert seen == {0}
    assert len({policy(obs)["agent_1"] for _ in range(50)}) == 5


# ------------------------------------------------------------------------------------ figure
def test_trajectory_figure(tmp_path):
    env = pymunk_fair.parallel_env("nav5-walls")  # no render mode needed
    rec = pymunk_fair.record_episode(env, seed=2, max_steps=12)
    assert rec.positions.shape == (13, 5, 2) and rec.finished.shape == (13, 5)
    np.testing.assert_array_equal(rec.path_length, env.path_length)
    fig = pymunk_fair.plot_trajectory(rec, tmp_path / "t.png", size_in=4.0, dpi=100)
    img = iio.imread(tmp_path / "t.png")
    assert img.shape[:2] == (round(100 * (4.0 + 0.45)), 400)
    assert "F = " in fig.axes[0].get_title()


# ------------------------------------------------------------------------------------ CLI
def test_cli_render_writes_video_and_trajectory(tmp_path):
    out = _cli("render", "nav3", "--steps", "8", "--seed", "1", "--out", str(tmp_path / "a.gif"),
               "--trajectory", str(tmp_path / "a.png"), "--set", "render.width=200",
               "--set", "render.height=160")
    assert out.returncode == 0, out.stderr
    assert "wrote" in out.stdout and "9/9 frames" in out.stderr  # the progress bar
    assert _decode(tmp_path / "a.gif") == (9, (200, 160))
    assert iio.imread(tmp_path / "a.png").ndim == 3


@pytest.mark.parametrize(
    "args, line",
    [
        (["--checkpoint", "c.pt", "--out", "a.mp4"],
         "c.pt: no such checkpoint file or run folder, nor a shipped model name (shipped: "
         f"{', '.join(shipped_model_names())})"),
        (["--out", "a.avi"], "--out a.avi: expected a .mp4 or .gif file"),
        ([], "render: nothing to write; give --out FILE.mp4|FILE.gif and/or --trajectory FILE.png"),
    ],
)
def test_cli_render_bad_input(tmp_path, args, line):
    out = _cli("render", "nav3", *args, cwd=tmp_path)
    assert out.returncode == 2
    assert out.stderr.strip() == line
    assert list(tmp_path.iterdir()) == []
