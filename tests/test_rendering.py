"""Rendering: headless frames, the fixed camera, pixel placement, and lazy pygame."""

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from pettingzoo.test import render_test

import pymunk_fair
from pymunk_fair.rendering import AGENT_COLORS, Camera, Renderer
from pymunk_fair.scenario import load_scenario

# Three agents at known points, goals and obstacles far from them: nothing else is drawn there.
KNOWN = {
    "agents": {"points": [[0.5, 0.5], [-0.6, -0.2], [0.1, -0.7]], "radius": 0.05},
    "goals": {"points": [[-0.8, 0.8], [0.8, -0.8], [-0.8, -0.8]]},
    "obstacles": {"count": 1, "points": [[0.8, 0.8]]},
}


def _known_env(**render):
    sc = load_scenario("nav3", **KNOWN, render=render) if render else load_scenario("nav3", **KNOWN)
    return pymunk_fair.parallel_env(sc, render_mode="rgb_array")


def _step_all(env, action=1):
    return env.step({a: action for a in env.agents})


def _run(code: str, **env_vars) -> subprocess.CompletedProcess:
    """Run ``code`` in a fresh interpreter (no pygame loaded by this test process)."""
    environ = {k: v for k, v in os.environ.items() if not k.startswith("SDL_")}
    environ.pop("DISPLAY", None)
    environ.pop("WAYLAND_DISPLAY", None)
    environ.update(env_vars)
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True,
                          text=True, env=environ, timeout=120)


# ------------------------------------------------------------------------------------ lazy
def test_import_create_and_step_never_load_pygame_or_matplotlib():
    out = _run("""
        import sys
        import pymunk_fair
        for mode in (None, "rgb_array"):  # rgb_array too: nothing until render() is called
            env = pymunk_fair.parallel_env("nav3", render_mode=mode)
            obs, _ = env.reset(seed=0)
            env.step({a: 1 for a in env.agents})
            env.close()
        heavy = [m for m in ("pygame", "matplotlib", "imageio", "PIL") if m in sys.modules]
        print("loaded:", heavy)
    """)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "loaded: []"


def test_rgb_array_never_initialises_display_or_audio():
    out = _run("""
        import pymunk_fair, pygame
        env = pymunk_fair.parallel_env("nav3", render_mode="rgb_array")
        env.reset(seed=0)
        frame = env.render()
        print(frame.shape, pygame.display.get_init(), pygame.mixer.get_init())
    """)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "(700, 700, 3) False None"
    assert "pygame-ce" not in out.stdout  # the support banner is hidden


def test_human_mode_without_a_display_warns_and_draws_off_screen():
    out = _run("""
        import pymunk_fair, pygame
        env = pymunk_fair.parallel_env("nav3", render_mode="human")
        env.reset(seed=0)
        print("display before render:", pygame.display.get_init())
        env.step({a: 1 for a in env.agents})  # human mode renders inside step
        print(env.render(), pygame.display.get_init(), pygame.mixer.get_init())
        env.close()
        print("after close:", pygame.display.get_init())
    """)
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines() == [
        "display before render: False", "None True None", "after close: False"
    ]
    assert "no display available" in out.stderr


def test_human_window_closed_by_the_user_keeps_the_env_running():
    import pygame  # the test run's SDL driver is dummy (conftest): no real window

    env = pymunk_fair.parallel_env("nav3", render_mode="human")
    env.reset(seed=0)
    assert env.render() is None and pygame.display.get_init()
    pygame.event.post(pygame.event.Event(pygame.QUIT))
    assert env.render() is None
    assert not pygame.display.get_init()  # its only window is gone
    env.step({a: 1 for a in env.agents})  # renders nothing, raises nothing
    env.close()


# ------------------------------------------------------------------------------------ pettingzoo
@pytest.mark.parametrize("name", pymunk_fair.bundled_scenarios())
def test_pettingzoo_render_test(name):
    render_test(lambda render_mode=None: pymunk_fair.env(name, render_mode=render_mode))


# ------------------------------------------------------------------------------------ frames
def test_frame_shape_and_size_are_configurable():
    env = pymunk_fair.parallel_env("nav5", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (700, 700, 3) and frame.dtype == np.uint8
    assert frame.flags.writeable and frame.std() > 0  # a drawing, not a blank frame
    env = pymunk_fair.parallel_env("nav5", render_mode="rgb_array",
                                   render__width=641, render__height=360)
    env.reset(seed=0)
    assert env.render().shape == (360, 641, 3)


def test_consecutive_frames_differ_when_agents_move_and_camera_stays():
    env = _known_env(show_overlay=False)
    env.reset(seed=0)
    first = env.render()
    frames = [first]
    for _ in range(3):
        _step_all(env, 1)  # every agent pushes +x
        frames.append(env.render())
    for a, b in zip(frames, frames[1:], strict=False):
        assert not np.array_equal(a, b)
    # The fixed camera: the arena's corners are at the same pixels in every frame.
    cam = env._renderer.camera
    for corner in ([-1.0, 1.0], [1.0, -1.0]):
        r, c = cam.pixel_index(np.array(corner) - [0.002, -0.002] * np.sign(corner))
        assert all(np.array_equal(f[r, c], first[r, c]) for f in frames)
    assert env._renderer.camera == Camera.from_config(env.scenario.render, 1.0)


def test_reset_clears_trails_and_redraws_the_layout():
    a = pymunk_fair.parallel_env("nav5", render_mode="rgb_array")
    a.reset(seed=1)
    a.render()
    for _ in range(5):
        _step_all(a, 3)
    a.render()
    a.reset(seed=7)
    b = pymunk_fair.parallel_env("nav5", render_mode="rgb_array")
    b.reset(seed=7)
    assert np.array_equal(a.render(), b.render())


def test_options_change_the_drawing():
    base = pymunk_fair.parallel_env("nav7-walls", render_mode="rgb_array")
    base.reset(seed=2)
    plain = base.render()
    for option in ("show_sensing", "show_edges"):
        env = pymunk_fair.parallel_env("nav7-walls", render_mode="rgb_array",
                                       **{f"render__{option}": True})
        env.reset(seed=2)
        assert not np.array_equal(env.render(), plain), option
    env = pymunk_fair.parallel_env("formation-arrow", render_mode="rgb_array",
                                   render__show_edges=True, render__show_sensing=True)
    env.reset(seed=0)
    assert env.render().shape == (700, 700, 3)


# ------------------------------------------------------------------------------------ camera
def test_world_to_pixel_default_camera():
    cam = Camera.from_config(load_scenario("nav3").render, 1.0)  # view [-1.25, 1.25]^2
    assert cam.scale == pytest.approx(280.0)
    px = cam.world_to_pixel([[0.0, 0.0], [-1.25, 1.25], [1.25, -1.25], [0.5, 0.5]])
    np.testing.assert_allclose(px, [[350, 350], [0, 0], [700, 700], [490, 210]])
    assert cam.pixel_index([0.5, 0.5]) == (210, 490)  # (row, column); y up


def test_world_to_pixel_letterbox_and_custom_view():
    sc = load_scenario("nav3", render={"width": 800, "height": 400})
    wide = Camera.from_config(sc.render, 1.0)
    assert wide.scale == pytest.approx(160.0) and wide.offset == pytest.approx((200.0, 0.0))
    np.testing.assert_allclose(wide.world_to_pixel([0.0, 0.0]), [400.0, 200.0])
    np.testing.assert_allclose(wide.world_to_pixel([-1.25, -1.25]), [200.0, 400.0])
    view = load_scenario("nav3", render={"view": [[0, 0], [2, 1]]}).render
    cam = Camera.from_config(view, 1.0)  # 2 x 1 world box on a square frame: bands top/bottom
    assert cam.scale == pytest.approx(350.0) and cam.offset == pytest.approx((0.0, 175.0))
    np.testing.assert_allclose(cam.world_to_pixel([[0, 1], [2, 0], [1, 0.5]]),
                               [[0, 175], [700, 525], [350, 350]])
    assert cam.length(0.1) == pytest.approx(35.0)


def test_agent_is_drawn_at_the_computed_pixel():
    env = _known_env()
    env.reset(seed=0)
    renderer = Renderer(env, mode="rgb_array", labels=False)  # no digit over the centre
    frame = renderer.render(env)
    cam = renderer.camera
    assert cam.pixel_index([0.5, 0.5]) == (210, 490)
    for i, p in enumerate(env.world.agent_pos):
        r, c = cam.pixel_index(p)
        assert tuple(frame[r, c]) == AGENT_COLORS[i], (i, p)
        # 0.8 radius away on either side is still the agent; 2 radii away it is not.
        d = round(0.8 * cam.length(0.05))
        assert tuple(frame[r, c - d]) == tuple(frame[r, c + d]) == AGENT_COLORS[i]
        far = round(2 * cam.length(0.05))
        assert tuple(frame[r, c + far]) != AGENT_COLORS[i]
    # The env's own renderer draws the same discs, labelled.
    labelled = env.render()
    for i, p in enumerate(env.world.agent_pos):
        r, c = cam.pixel_index(p)
        assert tuple(labelled[r, c - 10]) == AGENT_COLORS[i]


def test_finished_agent_and_occupancy_are_drawn():
    # Agent 0 starts on goal 0: it finishes at the first step and holds it (eta = 1).
    sc = load_scenario("nav3", agents={"points": [[0.0, 0.0], [-0.6, -0.2], [0.1, -0.7]]},
                       goals={"points": [[0.0, 0.0], [0.8, -0.8], [-0.8, -0.8]]},
                       obstacles={"count": 0}, render={"show_overlay": False},
                       episode={"finish_on": "any_free_goal"})
    env = pymunk_fair.parallel_env(sc, render_mode="rgb_array")
    env.reset(seed=0)
    before = env.render()
    env.step({a: 0 for a in env.agents})
    assert env.finished[0] and env.obs_batch.eta[0] == 1.0
    after = env.render()
    cam = env._renderer.camera
    r, c = cam.pixel_index([0.0, 0.0])
    ring = round(cam.length(0.05) * 1.25)  # between the agent and the halo: the goal's fill
    assert not np.array_equal(before[r - ring - 3: r + ring + 4, c - ring - 3: c + ring + 4],
                              after[r - ring - 3: r + ring + 4, c - ring - 3: c + ring + 4])


def test_bad_mode_and_render_before_reset_are_refused():
    env = pymunk_fair.parallel_env("nav3", render_mode="rgb_array")
    with pytest.raises(RuntimeError, match=r"before reset\(\)"):
        env.render()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="mode 'video'"):
        Renderer(env, mode="video")
    assert env.render().shape == (700, 700, 3)  # the failed first call left nothing behind
