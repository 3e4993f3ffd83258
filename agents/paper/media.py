"""The images of the README and of docs/rendering.md, made by one command from the repository
root::

    python -m agents.paper.media

It runs each documented ``pymunk-fair render`` command of :data:`MEDIA` as written, then
records in ``docs/media/media.json`` what each made: the command, the episode's steps and its
F, S and D as ``render`` printed them, the GIF's frame count and size, and the SHA-256 of
every file. ``tests/test_media.py`` checks that the committed files are the ones recorded
there and that the same commands, rerun without the video, still give that episode.
"""

from __future__ import annotations

import hashlib
import json
import re
import shlex
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = ["MANIFEST", "MEDIA", "Media", "main", "make_media", "parse_render_output"]

ROOT = Path(__file__).resolve().parents[2]
#: What :func:`make_media` records, relative to the repository root.
MANIFEST = Path("docs/media/media.json")


@dataclass(frozen=True)
class Media:
    """One documented ``pymunk-fair render`` command and the files it writes."""

    name: str
    argv: tuple[str, ...]  #: the arguments after ``pymunk-fair``

    @property
    def command(self) -> str:
        return shlex.join(["pymunk-fair", *self.argv])

    def option(self, flag: str) -> str | None:
        args = list(self.argv)
        return args[args.index(flag) + 1] if flag in args else None

    @property
    def files(self) -> list[str]:
        return [f for f in (self.option("--out"), self.option("--trajectory")) if f]


MEDIA: tuple[Media, ...] = (
    # README.md and docs/rendering.md: the shipped nav3 FA+FR model on 5 agents.
    Media("nav5", (
        "render", "nav5", "--checkpoint", "models/nav3-fafr.pt", "--steps", "25", "--seed", "2",
        "--hold", "1.5", "--out", "docs/media/nav5.gif",
        "--trajectory", "docs/media/nav5-trajectory.png",
        "--set", "render.width=480", "--set", "render.height=480")),
)

_TRAJECTORY = re.compile(r"^wrote (?P<file>\S+) \((?P<steps>\d+) steps; F (?P<F>[\d.]+), "
                         r"S (?P<S>[\d.]+) %, D (?P<D>[\d.]+)\)$", re.M)
_VIDEO = re.compile(r"^wrote (?P<file>\S+) \((?P<frames>\d+) frames, (?P<w>\d+)x(?P<h>\d+)\)$",
                    re.M)


def parse_render_output(stdout: str) -> dict[str, Any]:
    """What ``pymunk-fair render`` printed: the episode (steps, F, S, D, as printed) from the
    trajectory line and, when a video was written, its frames and size."""
    found = _TRAJECTORY.search(stdout)
    if found is None:
        raise ValueError(f"render printed no trajectory line with F, S and D: {stdout!r}")
    out: dict[str, Any] = {"steps": int(found["steps"]), "F": found["F"], "S": found["S"],
                           "D": found["D"]}
    video = _VIDEO.search(stdout)
    if video is not None:
        out.update(frames=int(video["frames"]), size=[int(video["w"]), int(video["h"])])
    return out


def run_render(argv: list[str], cwd: Path) -> str:
    """``pymunk-fair ARGV`` in ``cwd`` (this interpreter's ``agents.cli``); its stdout."""
    res = subprocess.run([sys.executable, "-m", "agents.cli", *argv], cwd=cwd,
                         capture_output=True, text=True, timeout=600)
    if res.returncode != 0:
        raise RuntimeError(f"{shlex.join(argv)}: exit {res.returncode}: {res.stderr.strip()}")
    return res.stdout


def sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def make_media(root: Path = ROOT) -> dict[str, Any]:
    """Run every command of :data:`MEDIA` in ``root`` and write its manifest; returns it."""
    manifest: dict[str, Any] = {}
    for media in MEDIA:
        for name in media.files:
            (root / name).parent.mkdir(parents=True, exist_ok=True)
        record = parse_render_output(run_render(list(media.argv), root))
        record["command"] = media.command
        record["files"] = {name: sha256(root / name) for name in media.files}
        manifest[media.name] = record
    (root / MANIFEST).write_text(json.dumps(manifest, indent=1) + "\n", encoding="utf-8")
    return manifest


def main() -> None:
    for name, record in make_media().items():
        print(f"{name}: {record['steps']} steps, F {record['F']}, S {record['S']} %, "
              f"D {record['D']}: {', '.join(record['files'])}")
    print(f"wrote {MANIFEST}")


if __name__ == "__main__":
    main()
