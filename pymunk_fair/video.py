"""Videos of episodes: :func:`record_video`, the :class:`RecordEpisodes` wrapper and policies.

Writers: ``.mp4`` through imageio-ffmpeg's bundled ffmpeg (H.264, frames streamed to it at
their own size, never rescaled to a multiple of 16) and ``.gif`` through pillow (frames kept
zlib-compressed until ``close``, which picks one palette for the whole clip: GIFs are for
short clips, use ``.mp4`` for long ones). pygame, imageio, pillow and rich are imported
inside the functions that need them, so ``import pymunk_fair`` stays light.

A video of an episode of T steps has T + 1 frames: the state after ``reset`` and after each
step.
"""

from __future__ import annotations

import os
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from pettingzoo.utils.wrappers import BaseParallelWrapper

if TYPE_CHECKING:
    from .env import FairNavEnv

__all__ = [
    "VIDEO_SUFFIXES",
    "Policy",
    "RecordEpisodes",
    "VideoWriter",
    "greedy_policy",
    "random_policy",
    "record_video",
]

#: A policy maps the observations of the live agents to their actions.
Policy = Callable[[dict[str, Any]], dict[str, Any]]

VIDEO_SUFFIXES = (".mp4", ".gif")


# ------------------------------------------------------------------------------------ writer
def _pack(rgb: np.ndarray) -> np.ndarray:
    """RGB pixels (..., 3) uint8 -> one uint32 key per pixel (flattened)."""
    a = rgb.reshape(-1, 3).astype(np.uint32)
    return (a[:, 0] << 16) | (a[:, 1] << 8) | a[:, 2]


def _unpack(keys: np.ndarray) -> np.ndarray:
    return np.stack([(keys >> 16) & 255, (keys >> 8) & 255, keys & 255], axis=1).astype(np.int32)


class _PaletteMapper:
    """Maps RGB frames onto one 256-colour palette by exact nearest colour.

    Pillow's own ``quantize(palette=...)`` maps through a reduced-precision cache, so even
    colours that are in the palette come out shifted; here each distinct colour is matched
    once (a lookup table over all 2^24 colours) and exact colours stay exact.
    """

    def __init__(self, sample: np.ndarray, n_exact: int = 64) -> None:
        from PIL import Image

        keys, counts = np.unique(_pack(sample), return_counts=True)
        exact = keys[np.argsort(-counts, kind="stable")[:n_exact]]
        rest = Image.fromarray(sample).quantize(
            256 - len(exact), method=Image.Quantize.MAXCOVERAGE, dither=Image.Dither.NONE
        )
        extra = np.array(rest.getpalette()[: 3 * (256 - len(exact))], dtype=np.uint8)
        merged = np.concatenate([exact, _pack(extra)])
        _, first = np.unique(merged, return_index=True)
        self.colors = _unpack(merged[np.sort(first)][:256])  # exact ones first, no duplicates
        flat = np.zeros((256, 3), dtype=np.uint8)
        flat[: len(self.colors)] = self.colors
        self._palette = flat.ravel().tolist()
        self._lut = np.full(1 << 24, -1, dtype=np.int16)

    def image(self, frame: np.ndarray) -> Any:
        """A pillow "P" image of ``frame`` (H, W, 3) on the shared palette."""
        from PIL import Image

        keys = _pack(frame)
        idx = self._lut[keys]
        missing = idx < 0
        if missing.any():
            new = np.unique(keys[missing])
            d = ((_unpack(new)[:, None, :] - self.colors[None, :, :]) ** 2).sum(axis=2)
            self._lut[new] = d.argmin(axis=1)
            idx = self._lut[keys]
        img = Image.fromarray(idx.astype(np.uint8).reshape(frame.shape[:2]), mode="P")
        img.putpalette(self._palette)
        return img


class VideoWriter:
    """Streams ``(H, W, 3)`` uint8 frames to ``.mp4`` (ffmpeg) or ``.gif`` (pillow).

    Parameters
    ----------
    path : output file; the suffix picks the format.
    fps : frames per second.
    hold_last_s : extra seconds the last frame of a GIF stays on screen before it loops
        (a longer delay on that frame, not extra frames); 0 for none.
    """

    def __init__(self, path: str | os.PathLike, fps: float, hold_last_s: float = 0.0) -> None:
        self.path = Path(path)
        self.suffix = self.path.suffix.lower()
        if self.suffix not in VIDEO_SUFFIXES:
            raise ValueError(f"{self.path}: expected a .mp4 or .gif file")
        if not fps > 0:
            raise ValueError(f"fps {fps}: expected a positive number")
        self.fps = float(fps)
        self.hold_last_s = float(hold_last_s)
        self.frames_written = 0
        self.size: tuple[int, int] | None = None  # (width, height) of the first frame
        self._ffmpeg: Any = None
        self._gif: list[bytes] = []  # zlib-compressed RGB frames, until close
        self.path.parent.mkdir(parents=True, exist_ok=True)

    def append(self, frame: np.ndarray) -> None:
        """Add one frame; every frame must have the size of the first."""
        frame = np.asarray(frame)
        if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
            raise ValueError(f"frame: expected (H, W, 3) uint8, got {frame.shape} {frame.dtype}")
        h, w = frame.shape[:2]
        if self.size is None:
            self.size = (w, h)
            if self.suffix == ".mp4":
                self._ffmpeg = self._open_mp4(w, h)
        elif self.size != (w, h):
            raise ValueError(f"frame of {w}x{h} in a video of {self.size[0]}x{self.size[1]}")
        if self.suffix == ".mp4":
            self._ffmpeg.send(np.ascontiguousarray(frame))
        else:
            # One palette for the whole GIF needs every frame first; flat drawings compress
            # ~20x with zlib, so holding them costs little.
            self._gif.append(zlib.compress(np.ascontiguousarray(frame).tobytes(), 1))
        self.frames_written += 1

    def _open_mp4(self, w: int, h: int) -> Any:
        import imageio_ffmpeg

        # yuv420p plays everywhere but needs even sides; odd sides keep full chroma instead of
        # being resized (macro_block_size=1: never rescaled).
        pix_fmt = "yuv420p" if w % 2 == 0 and h % 2 == 0 else "yuv444p"
        gen = imageio_ffmpeg.write_frames(
            str(self.path),
            (w, h),
            fps=self.fps,
            codec="libx264",
            pix_fmt_out=pix_fmt,
            quality=None,
            macro_block_size=1,
            # crf 20 keeps thin trails crisp; "stillimage" tuning suits flat-colour drawings.
            output_params=["-crf", "20", "-tune", "stillimage", "-preset", "medium"],
            ffmpeg_log_level="error",
        )
        gen.send(None)  # start ffmpeg
        return gen

    def close(self) -> None:
        """Finish the file (nothing is written for a video with no frames)."""
        if self._ffmpeg is not None:
            self._ffmpeg.close()
            self._ffmpeg = None
        if self._gif:
            self._write_gif()

    def _write_gif(self) -> None:
        packed, self._gif = self._gif, []
        w, h = self.size

        def rgb(k: int) -> np.ndarray:
            return np.frombuffer(zlib.decompress(packed[k]), dtype=np.uint8).reshape(h, w, 3)

        # One palette for the whole clip, from up to 16 frames spread over it: the 64 most
        # frequent colours exactly (background, arena, grid, agents: no tinted flat areas),
        # plus max-coverage colours for the rest (a trail that fades in late keeps its hue;
        # a first-frame palette turned light trails grey). Shared colours also keep unchanged
        # pixels byte-identical, so pillow stores only changed rectangles.
        picks = np.unique(np.linspace(0, len(packed) - 1, min(16, len(packed))).round().astype(int))
        mapper = _PaletteMapper(np.concatenate([rgb(int(k)) for k in picks], axis=0))
        frames = (mapper.image(rgb(k)) for k in range(len(packed)))
        first = next(frames)
        ms = 1000.0 / self.fps
        # GIF delays are centiseconds: round each one, hold the last frame if asked.
        durations = [10 * round(ms / 10)] * len(packed)
        durations[-1] += 10 * round(1000.0 * self.hold_last_s / 10)
        first.save(
            self.path,
            format="GIF",
            save_all=True,
            append_images=frames,
            duration=durations,
            loop=0,
            # Pillow then stores only the changed rectangle of each frame (3x smaller).
            optimize=True,
            disposal=1,
        )

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ------------------------------------------------------------------------------------ policies
def _unwrap(env: Any) -> FairNavEnv:
    return env.unwrapped if hasattr(env, "unwrapped") else env


def random_policy(env: Any, seed: int | None = None) -> Policy:
    """Uniformly random legal actions (from each agent's ``action_mask``), from its own seeded
    generator, so the env's RNG and spaces are left alone."""
    base = _unwrap(env)
    rng = np.random.default_rng(seed)
    continuous = getattr(base, "continuous", False)

    def act(obs: dict[str, Any]) -> dict[str, Any]:
        actions: dict[str, Any] = {}
        for agent, o in obs.items():
            if continuous:
                actions[agent] = rng.uniform(-1.0, 1.0, 2).astype(np.float32)
                continue
            if isinstance(o, dict) and "action_mask" in o:
                mask = o["action_mask"]
            else:  # flat observations carry no mask; the env's own is the same array
                mask = base.action_masks[base.agent_name_mapping[agent]]
            actions[agent] = int(rng.choice(np.flatnonzero(mask)))
        return actions

    return act


def greedy_policy(env: Any, gain: float = 3.0) -> Policy:
    """A scripted baseline, not a learned one: every agent steers to its currently assigned
    target, choosing the discrete action whose next velocity is closest to ``gain`` x the
    offset (capped at the speed limit), so it brakes before arriving instead of overshooting.
    Useful for demos and smoke tests."""
    base = _unwrap(env)
    sc = base.scenario
    retained = 1.0 - sc.world.damping
    dv = sc.world.force * sc.world.dt  # velocity change of one step of a unit action
    dirs = np.array([[0, 0], [1, 0], [-1, 0], [0, 1], [0, -1]], dtype=np.float64)
    vmax = sc.world.max_speed

    def act(obs: dict[str, Any]) -> dict[str, Any]:
        pos, vel = base.world.agent_pos, base.world.agent_vel
        actions: dict[str, Any] = {}
        for agent in obs:
            i = base.agent_name_mapping[agent]
            goal = base.assigned[i]
            if base.finished[i] or goal < 0:
                actions[agent] = np.zeros(2, np.float32) if base.continuous else 0
                continue
            want = gain * (base.targets[goal] - pos[i])
            speed = float(np.linalg.norm(want))
            if speed > vmax:
                want *= vmax / speed
            if base.continuous:
                u = (want - retained * vel[i]) / dv
                actions[agent] = np.clip(u, -1.0, 1.0).astype(np.float32)
                continue
            nxt = retained * vel[i] + dv * dirs
            actions[agent] = int(np.argmin(np.linalg.norm(nxt - want, axis=1)))
        return actions

    return act


# ------------------------------------------------------------------------------------ recording
def _check_rgb_env(env: Any, what: str) -> None:
    if getattr(env, "render_mode", None) != "rgb_array":
        raise ValueError(
            f"{what}: the env needs render_mode='rgb_array' (got {env.render_mode!r}),"
            " e.g. pymunk_fair.parallel_env(name, render_mode='rgb_array')"
        )


def record_video(
    env: Any,
    policy: Policy | None,
    path: str | os.PathLike,
    episodes: int = 1,
    fps: float | None = None,
    *,
    seed: int | None = None,
    max_steps: int | None = None,
    progress: bool = False,
    hold_last_s: float = 0.0,
    on_step: Callable[[Any, int, int], None] | None = None,
) -> int:
    """Run ``episodes`` episodes of a ParallelEnv and write every frame to ``path``.

    Parameters
    ----------
    env : a ParallelEnv made with ``render_mode="rgb_array"`` (wrappers are fine).
    policy : observations of the live agents -> their actions; None for
        :func:`random_policy` seeded by ``seed``.
    path : ``.mp4`` or ``.gif``.
    episodes : episodes, one after the other in the same file.
    fps : frames per second; default the scenario's ``render.fps``.
    seed : seeds the first ``reset`` (later episodes continue the env's generator).
    max_steps : stop an episode after this many steps (default: when it ends).
    progress : show a progress bar (rich) on stderr.
    hold_last_s : GIF only: keep the last frame this many extra seconds before looping.
    on_step : called as ``on_step(env, episode, step)`` after reset (step 0) and each step.

    Returns the number of frames written: per episode, 1 + its steps.
    """
    _check_rgb_env(env, "record_video")
    if episodes < 1:
        raise ValueError(f"episodes {episodes}: expected at least 1")
    base = _unwrap(env)
    if policy is None:
        policy = random_policy(env, seed)
    if fps is None:
        fps = base.scenario.render.fps
    length = base.scenario.episode.length
    per_episode = length if max_steps is None else min(length, max_steps)
    total = episodes * (per_episode + 1)

    bar = None
    if progress:
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

        bar = Progress(
            TextColumn(f"writing {Path(path).name}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("frames"),
            console=Console(stderr=True),
            transient=False,
        )
        bar.start()
        task = bar.add_task("frames", total=total)

    written = 0
    try:
        with VideoWriter(path, fps, hold_last_s=hold_last_s) as writer:
            for ep in range(episodes):
                obs, _ = env.reset(seed=seed if ep == 0 else None)
                if hasattr(policy, "begin_episodes"):  # a stateful policy (FEN) starts afresh
                    policy.begin_episodes(1, len(env.agents))
                writer.append(env.render())
                if on_step is not None:
                    on_step(env, ep, 0)
                step = 0
                while env.agents and (max_steps is None or step < max_steps):
                    # Only live agents act: with episode.remove_finished, an agent that
                    # finished at the last step is in obs but no longer in env.agents.
                    obs, *_ = env.step(policy({a: obs[a] for a in env.agents}))
                    step += 1
                    writer.append(env.render())
                    if on_step is not None:
                        on_step(env, ep, step)
                    if bar is not None:
                        bar.advance(task)
                if bar is not None:
                    # An episode that ended early has fewer frames: the bar shows true counts.
                    total -= per_episode - step
                    bar.update(task, total=total)
                    bar.advance(task)  # its reset frame
            written = writer.frames_written
    finally:
        if bar is not None:
            bar.stop()
    return written


class RecordEpisodes(BaseParallelWrapper):
    """A ParallelEnv wrapper that writes each recorded episode to its own video file.

    ``folder/{name_prefix}-episode-{k:04d}.{format}``; an episode is written when it ends,
    at the next ``reset``, or at ``close``. ``episode_trigger(k)`` picks the episodes to
    record (all by default).

    Example::

        env = RecordEpisodes(pymunk_fair.parallel_env("nav5", render_mode="rgb_array"), "videos")
        obs, _ = env.reset(seed=0)
        while env.agents:
            obs, *_ = env.step({a: env.action_space(a).sample() for a in env.agents})
        env.close()   # videos/nav5-episode-0000.mp4
    """

    def __init__(
        self,
        env: Any,
        folder: str | os.PathLike,
        episode_trigger: Callable[[int], bool] | None = None,
        name_prefix: str | None = None,
        fps: float | None = None,
        format: str = "mp4",
    ) -> None:
        super().__init__(env)
        _check_rgb_env(env, "RecordEpisodes")
        if f".{format}" not in VIDEO_SUFFIXES:
            raise ValueError(f"format {format!r}: expected 'mp4' or 'gif'")
        base = _unwrap(env)
        self.folder = Path(folder)
        self.episode_trigger = episode_trigger or (lambda k: True)
        self.name_prefix = name_prefix or base.scenario.name
        self.fps = fps if fps is not None else base.scenario.render.fps
        self.format = format
        self.episode_id = -1
        #: Files written so far, in order.
        self.videos: list[Path] = []
        self._writer: VideoWriter | None = None

    def _finish(self) -> None:
        if self._writer is not None:
            self._writer.close()
            if self._writer.frames_written:
                self.videos.append(self._writer.path)
            self._writer = None

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        self._finish()
        out = self.env.reset(seed=seed, options=options)
        self.episode_id += 1
        if self.episode_trigger(self.episode_id):
            name = f"{self.name_prefix}-episode-{self.episode_id:04d}.{self.format}"
            self._writer = VideoWriter(self.folder / name, self.fps)
            self._writer.append(self.env.render())
        return out

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        out = self.env.step(actions)
        if self._writer is not None:
            self._writer.append(self.env.render())
            if not self.env.agents:
                self._finish()
        return out

    def close(self) -> None:
        self._finish()
        self.env.close()

