"""The README's and docs/rendering.md's images are what their documented commands make:
``python -m agents.paper.media`` made them and recorded each command's episode in
docs/media/media.json; the committed files are those recorded there, the docs show those
commands, and each episode, rerun without its video, still gives the recorded steps, F, S
and D."""

from __future__ import annotations

import json
import re
import shlex
from pathlib import Path

import pytest

from agents.paper.media import MANIFEST, MEDIA, parse_render_output, run_render, sha256

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def manifest() -> dict:
    return json.loads((ROOT / MANIFEST).read_text())


def _doc_commands(path: Path) -> list[list[str]]:
    """Every ``pymunk-fair render`` command of a doc's bash blocks, as argument lists."""
    text = path.read_text(encoding="utf-8")
    out = []
    for block in re.findall(r"```bash\n(.*?)```", text, re.S):
        for command in block.replace("\\\n", " ").splitlines():
            if command.strip().startswith("pymunk-fair render"):
                out.append(shlex.split(command))
    return out


def test_the_manifest_records_every_documented_media_command(manifest):
    assert set(manifest) == {m.name for m in MEDIA}
    for media in MEDIA:
        assert manifest[media.name]["command"] == media.command
        assert sorted(manifest[media.name]["files"]) == sorted(media.files)
    readme = _doc_commands(ROOT / "README.md")
    rendering = _doc_commands(ROOT / "docs" / "rendering.md")
    nav5 = ["pymunk-fair", *MEDIA[0].argv]
    assert nav5 in readme and nav5 in rendering
    for media in MEDIA[1:]:
        assert ["pymunk-fair", *media.argv] in rendering
    # Every image the two pages show is one of the recorded files.
    shown = set()
    for page, prefix in ((ROOT / "README.md", ""), (ROOT / "docs" / "rendering.md", "docs/")):
        text = page.read_text(encoding="utf-8")
        shown |= {prefix + m for m in re.findall(r"(?:src=\"|\]\()((?:docs/)?media/[\w.-]+)",
                                                 text)}
    recorded = {f for m in MEDIA for f in m.files}
    assert {s.replace("docs/docs/", "docs/") for s in shown} <= recorded


def test_the_committed_media_are_the_recorded_ones(manifest):
    from PIL import Image

    for media in MEDIA:
        record = manifest[media.name]
        for name, digest in record["files"].items():
            assert sha256(ROOT / name) == digest, \
                f"{name} is not what {MANIFEST} records; remake both: python -m agents.paper.media"
        gif = media.option("--out")
        if gif:
            with Image.open(ROOT / gif) as im:
                assert im.n_frames == record["frames"] == record["steps"] + 1
                assert list(im.size) == record["size"]


@pytest.mark.parametrize("media", MEDIA, ids=lambda m: m.name)
def test_each_episode_still_gives_the_recorded_numbers(media, manifest, tmp_path):
    """The documented command, rerun with its figure in tmp_path and no video (cheap)."""
    argv = list(media.argv)
    if "--out" in argv:
        i = argv.index("--out")
        del argv[i:i + 2]
    i = argv.index("--trajectory")
    argv[i + 1] = str(tmp_path / "figure.png")
    for flag in ("--checkpoint",):  # inputs are read from the checkout
        if flag in argv:
            j = argv.index(flag)
            argv[j + 1] = str(ROOT / argv[j + 1])
    got = parse_render_output(run_render(argv, tmp_path))
    record = manifest[media.name]
    assert {k: got[k] for k in ("steps", "F", "S", "D")} == \
        {k: record[k] for k in ("steps", "F", "S", "D")}, \
        f"{media.command} now plays another episode; remake the media: python -m agents.paper.media"
