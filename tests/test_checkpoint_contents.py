"""What a checkpoint holds is checked before anything is built from it: the recorded scenario
(like a scenario file), the recorded network (known fields within limits, the same names and
shapes as the weights) and the weights (dense, float32, finite). Files that are not
checkpoints get one clear line each, with none of torch's own text or warnings."""

from __future__ import annotations

import copy
import os
import pickle
import subprocess
import sys
import warnings
from pathlib import Path

import pytest
import torch
from conftest import save_payload

from agents.checkpoint import CheckpointError, load_checkpoint
from agents.policy import load_policy

MODELS = Path(__file__).resolve().parents[1] / "models"
SHIPPED = MODELS / "nav3-fafr.pt"


def _save(tmp_path: Path, payload: dict, name: str = "ckpt.pt") -> Path:
    return save_payload(tmp_path, payload, name)


def _with(good: dict, change) -> dict:
    payload = copy.deepcopy(good)
    change(payload)
    return payload


def _first(payload: dict) -> str:
    return next(iter(payload["model"]))


def _set_first(payload: dict, tensor_of) -> None:
    key = _first(payload)
    payload["model"][key] = tensor_of(payload["model"][key])


def _nan(t: torch.Tensor) -> torch.Tensor:
    t = t.clone()
    t.view(-1)[0] = float("nan")
    return t


@pytest.mark.parametrize(
    ("change", "fragment"),
    [
        (lambda p: _set_first(p, _nan), r"weight 'actor_encoder.embed_node.weight' holds a "
                                        r"non-finite value \(nan\)"),
        (lambda p: _set_first(p, lambda t: t * float("inf")), r"non-finite value \(-?inf\)"),
        (lambda p: _set_first(p, lambda t: t.to(torch.complex64)), "has dtype complex64; "
                                                                   "expected float32"),
        (lambda p: p["model"].update({k: v.double() for k, v in p["model"].items()}),
         "has dtype float64; expected float32"),
        (lambda p: _set_first(p, lambda t: t.to(torch.int64)), "has dtype int64"),
        (lambda p: p["scenario"]["agents"].update(count=10**9),
         "recorded scenario: agents.count: 1000000000 is more than the limit"),
        (lambda p: p["scenario"]["world"].update(size=float("nan")),
         "recorded scenario: world.size: .*finite"),
        (lambda p: p["network"].update(hidden=8000),
         r"field 'network.hidden' is 8000; expected an integer in 1..4096"),
        (lambda p: p["network"].update(embed_dim=1000, hidden=4000),
         r"weight 'actor_encoder.embed_node.weight' has shape \(16, 11\); the recorded "
         r"network needs \(1000, 11\)"),
        (lambda p: p["network"].update(attention_layers=3),
         r"weight 'actor_encoder.convs.1.lin_key.weight' of the recorded network is missing"),
        (lambda p: p["network"].update(heads=True), "field 'network.heads' is True"),
        (lambda p: p["network"].update(share_encoder="yes"),
         "field 'network.share_encoder' is 'yes'; expected one of True, False"),
        (lambda p: p["model"].update(extra=torch.zeros(3)),
         "weight 'extra' in 'model' is not part of the recorded network"),
    ],
)
def test_load_policy_refuses_what_it_cannot_trust(tmp_path, good, change, fragment):
    path = _save(tmp_path, _with(good, change))
    with pytest.raises(CheckpointError, match=fragment) as err:
        load_policy(path)
    message = str(err.value)
    assert message.startswith(f"{path}: ") and "\n" not in message


def test_a_wide_recorded_network_is_refused_without_building_it(tmp_path, good, monkeypatch):
    """Within the limits but beside small weights: refused from shapes alone, no real module
    is built (the loader would otherwise allocate the whole recorded network)."""
    import agents.policy as policy_mod

    built = []
    real = policy_mod.ActorCritic

    def counting(cfg):
        model = real(cfg)
        if next(model.parameters()).device.type != "meta":
            built.append(cfg)
        return model

    monkeypatch.setattr(policy_mod, "ActorCritic", counting)
    path = _save(tmp_path, _with(good, lambda p: p["network"].update(embed_dim=1024,
                                                                      hidden=4096)))
    with pytest.raises(CheckpointError, match="incompatible weights"):
        load_policy(path)
    assert built == []


@pytest.mark.parametrize("name", ["nav3-fafr.pt", "nav3-fen.pt", "formation-circle-fafr.pt"])
def test_the_shipped_models_still_load(name):
    policy, payload = load_policy(MODELS / name)
    assert callable(policy.act) and payload["counters"]["env_steps"] > 0


def test_a_fen_checkpoint_with_a_wide_discriminator_is_refused(tmp_path):
    fen = torch.load(MODELS / "nav3-fen.pt", map_location="cpu", weights_only=True)
    path = _save(tmp_path, _with(fen, lambda p: p["network"].update(discriminator_hidden=900)))
    with pytest.raises(CheckpointError, match=r"weight 'discriminator.net.0.weight' has shape "
                                              r"\(64, 10\); the recorded network needs \(900, 10\)"):
        load_policy(path)


class _RunsCode:
    def __reduce__(self):
        return (os.getcwd, ())


def _files(tmp_path: Path, good: dict) -> dict[str, Path]:
    files = {}
    files["random"] = tmp_path / "random.pt"
    files["random"].write_bytes(bytes(range(256)) * 8)
    files["empty"] = tmp_path / "empty.pt"
    files["empty"].write_bytes(b"")
    files["pickle"] = tmp_path / "plain.pkl"
    files["pickle"].write_bytes(pickle.dumps({"a": 1}))
    files["truncated"] = tmp_path / "truncated.pt"
    files["truncated"].write_bytes(SHIPPED.read_bytes()[:5000])
    files["code"] = tmp_path / "code.pt"
    torch.save({**good, "x": _RunsCode()}, files["code"], pickle_protocol=2)
    files["code4"] = tmp_path / "code4.pt"
    torch.save({**good, "x": _RunsCode()}, files["code4"], pickle_protocol=4)
    files["version"] = tmp_path / "version.pt"
    torch.save({**good, "format_version": "1"}, files["version"])
    files["none"] = tmp_path / "none.pt"
    torch.save({"weights": torch.zeros(2)}, files["none"])
    files["list"] = tmp_path / "list.pt"
    torch.save([1, 2], files["list"])
    return files


EXPECTED = {
    "random": "is not a checkpoint (not a file written by torch.save)",
    "empty": "is not a checkpoint (it is empty)",
    "pickle": "is not a checkpoint (not a file written by torch.save)",
    "truncated": "is truncated or not a checkpoint (its zip archive is incomplete or damaged)",
    "code": "refused: it holds the Python object posix.getcwd, not only tensors and plain data "
            "(loading it could run code)",
    "code4": "is truncated or not a checkpoint (data torch's safe loader cannot read)",
    "version": "format version '1' (a str), expected the integer 1",
    "none": "is not a pymunk-fair checkpoint (no format_version field)",
    "list": "is not a pymunk-fair checkpoint (it holds a list, not a mapping of fields)",
}


def test_files_that_are_not_checkpoints_get_one_clear_line_each(tmp_path, good):
    files = _files(tmp_path, good)
    for name, path in files.items():
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # torch's warnings must not reach the user
            with pytest.raises(CheckpointError) as err:
                load_checkpoint(path)
        assert str(err.value) == f"{path}: {EXPECTED[name]}", name
    # Only a file that does hold a Python object is said to possibly run code.
    assert [n for n, m in EXPECTED.items() if "run code" in m] == ["code"]


#: ``pymunk-fair eval FILE`` for each FILE given, in one process (one import of torch instead
#: of one per file), each call's exit code written to stderr after what it printed there.
EVAL_EACH = """
import sys
from agents.cli import main
for path in sys.argv[1:]:
    sys.argv = ["pymunk-fair", "eval", path, "--agents", "3", "--episodes", "1"]
    try:
        main()
    except SystemExit as exc:
        print(f"exit {exc.code}", file=sys.stderr, flush=True)
"""


def test_the_cli_prints_only_our_line_for_a_refused_pickle(tmp_path, good):
    files = _files(tmp_path, good)
    names = ("code4", "pickle", "random")
    # The first call is the one a fresh process makes: a warning torch prints once per
    # process would show there, before our line, and fail the comparison.
    res = subprocess.run([sys.executable, "-c", EVAL_EACH, *(str(files[n]) for n in names)],
                         capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    expected = [line for n in names for line in (f"{files[n]}: {EXPECTED[n]}", "exit 2")]
    assert res.stderr.strip().splitlines() == expected
