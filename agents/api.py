"""What each ``pymunk-fair`` command does, as Python functions.

The command line (:mod:`agents.cli`) parses its options, calls one of these and prints what
it returns; the same work from Python is one call::

    from agents.api import evaluate_checkpoints, run_training, validate_scenario

    validate_scenario("nav3")
    result = run_training("nav3", "runs/nav3", steps=3200)
    rows = evaluate_checkpoints(["runs/nav3"], agents=(3, 5), episodes=10)

Bad input raises :class:`InputError` (a ``ValueError``) with one line naming the thing at
fault; a run that fails once started raises :class:`agents.train.TrainingError` or
:class:`agents.checkpoint.CheckpointError`. torch is imported only by the functions that need
it.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = [
    "Evaluation",
    "InputError",
    "RenderResult",
    "TrainingRun",
    "check_training_config",
    "eval_protocol",
    "evaluate_checkpoints",
    "prepare_evaluation",
    "prepare_training",
    "render_episode",
    "row_labels",
    "scenario_error",
    "run_training",
    "validate_scenario",
]


class InputError(ValueError):
    """Bad input to one of these functions; the message is one line naming what is at fault."""


def scenario_error(scenario: object, exc: Exception) -> InputError:
    """``exc`` as an :class:`InputError`, its message prefixed with ``scenario`` (the file or
    name given) unless it names it already."""
    msg, label = str(exc), str(scenario)
    return InputError(msg if msg.startswith(label) else f"{label}: {msg}")


def _load(scenario: Any, sets: Mapping[str, Any] | None) -> Any:
    """``scenario`` (a YAML file, a bundled name or a loaded Scenario) with ``sets`` applied
    (dotted keys, as ``--set``); ScenarioError when either is bad."""
    from pymunk_fair.scenario import Scenario, load_scenario

    if isinstance(scenario, Scenario):
        return scenario.override(**sets) if sets else scenario
    return load_scenario(scenario, **dict(sets or {}))


def _one_torch_thread() -> None:
    """Greedy rollouts are many tiny forward passes. On 2 cores a second torch thread gains a
    few percent while the machine is idle (an evaluation took 7.6 s against 8.1 s) and makes
    it several times slower while the other core is busy (the README's evaluation took 12
    minutes beside a training run instead of 2), so eval and render use one thread; the
    greedy actions, and so the rows, are the same either way."""
    import torch

    torch.set_num_threads(1)


# ------------------------------------------------------------------------------- validate


def validate_scenario(scenario: Any, sets: Mapping[str, Any] | None = None,
                      seeds: int = 3) -> Any:
    """Check ``scenario`` as ``pymunk-fair validate`` does and return it loaded.

    The file (or bundled name) is loaded with ``sets`` applied, its ``train:`` block read as
    ``train`` reads it, and ``seeds`` trial episodes run (seeds 0 .. seeds-1: a reset and 20
    random steps each, observations and rewards checked finite). :class:`InputError` naming
    the scenario and the field at fault when any of it fails.
    """
    from pymunk_fair.scenario import ScenarioError

    from .config import train_config

    try:
        sc = _load(scenario, sets)
        try:
            train_config(sc)  # the train: block, exactly as `train` reads it
        except ScenarioError as exc:  # "name: train.field: ..." -> "FILE: train.field: ..."
            raise ScenarioError(str(exc).removeprefix(f"{sc.name}: ")) from None
        for seed in range(seeds):
            _trial_episode(sc, seed)
    except ScenarioError as exc:
        raise scenario_error(scenario, exc) from None
    return sc


def _trial_episode(sc: Any, seed: int, steps: int = 20) -> None:
    """Reset ``sc`` with ``seed`` and take up to ``steps`` random actions; ScenarioError when a
    body cannot be placed or an observation or reward is not finite."""
    import numpy as np

    from pymunk_fair.env import FairNavEnv
    from pymunk_fair.scenario import ScenarioError

    def check(values: Iterable[Any], step: int) -> None:
        for value in values:
            for arr in (value.values() if isinstance(value, dict) else [value]):
                if not np.all(np.isfinite(np.asarray(arr, dtype=np.float64))):
                    raise ScenarioError(f"{sc.name}: step {step} with seed {seed} gives a "
                                        "non-finite observation or reward")

    env = FairNavEnv(sc)
    obs, _ = env.reset(seed=seed)
    check(obs.values(), 0)
    rng = np.random.default_rng(seed)
    continuous = sc.agents.action == "continuous"
    for step in range(1, min(steps, sc.episode.length) + 1):
        if not env.agents:
            break
        actions = {a: rng.uniform(-1.0, 1.0, 2).astype(np.float32) if continuous
                   else int(rng.integers(5)) for a in env.agents}
        obs, rewards, _, _, _ = env.step(actions)
        check([*obs.values(), *rewards.values()], step)
    env.close()


# --------------------------------------------------------------------------------- render


@dataclass
class RenderResult:
    """What :func:`render_episode` wrote: the video's frame count and size (None without a
    video) and the first episode's record (None without a trajectory figure)."""

    scenario: Any
    frames: int | None = None
    size: tuple[int, int] | None = None
    record: Any = None


def render_episode(
    scenario: Any,
    out: Path | None = None,
    trajectory: Path | None = None,
    *,
    checkpoint: Path | None = None,
    policy: str = "random",
    steps: int | None = None,
    episodes: int = 1,
    agents: int | None = None,
    seed: int = 0,
    fps: float | None = None,
    hold: float = 0.0,
    training_semantics: bool = False,
    sets: Mapping[str, Any] | None = None,
    progress: bool = True,
) -> RenderResult:
    """Render ``episodes`` episodes of ``scenario`` to a video ``out`` (.mp4 or .gif) and/or
    the first one to a trajectory figure ``trajectory`` (.png, .pdf, .svg).

    The actions come from ``checkpoint`` (a trained policy, shown under the evaluation
    semantics unless ``training_semantics``) or else ``policy``: ``random`` (legal actions
    seeded by ``seed``) or ``greedy`` (scripted). ``steps`` caps each episode (more than the
    episode length means a longer episode); ``agents`` sets the agent count, with as many goals
    on navigation scenarios. :class:`InputError` for a bad scenario or checkpoint, and for a
    failed write (``render: ...``).
    """
    from pymunk_fair.scenario import ScenarioError

    try:
        sc = _load(scenario, sets)
        if steps is not None and steps > sc.episode.length:
            # Asking for more steps than an episode has means a longer episode.
            sc = sc.override(**{"episode.length": steps})
        if agents is not None:  # as eval's --agents: the count, and as many goals if navigating
            try:
                # Agent groups keep their proportions.
                count = sc.agent_count_override(agents)
                if sc.formation is None:
                    count.update({"goals.count": agents, "goals.points": None})
                sc = sc.override(**count)
            except ScenarioError as exc:
                raise InputError(f"--agents {agents}: {exc}") from None
    except ScenarioError as exc:
        raise scenario_error(scenario, exc) from None

    import pymunk_fair
    from pymunk_fair.trajectory import TrajectoryRecorder, plot_trajectory, record_episode
    from pymunk_fair.video import greedy_policy, random_policy, record_video

    mode = "rgb_array" if out is not None else None
    env = pymunk_fair.parallel_env(sc, render_mode=mode)
    if checkpoint is not None:
        from .checkpoint import CheckpointError
        from .policy import check_policy_fits, load_policy

        _one_torch_thread()
        try:
            act, payload = load_policy(checkpoint)
            check_policy_fits(payload, sc)
        except CheckpointError as exc:
            env.close()
            raise InputError(str(exc)) from None
        if not training_semantics:
            # A trained policy is shown as it is deployed (paper 3.3): no assignment, an agent
            # finishes on any free goal.
            from .evaluate import eval_scenario

            env.close()
            env = pymunk_fair.parallel_env(eval_scenario(sc), render_mode=mode)
    else:
        act = random_policy(env, seed) if policy == "random" else greedy_policy(env)
    result = RenderResult(sc)
    try:
        if out is not None:
            recorder = TrajectoryRecorder()

            def keep_first(e: object, episode: int, step: int) -> None:
                if episode == 0:
                    (recorder.start if step == 0 else recorder.record)(e)

            result.frames = record_video(
                env, act, out, episodes=episodes, fps=fps, seed=seed, max_steps=steps,
                progress=progress, hold_last_s=hold,
                on_step=keep_first if trajectory is not None else None)
            result.size = (sc.render.width, sc.render.height)
            if trajectory is not None:
                result.record = recorder.result()
        elif trajectory is not None:
            result.record = record_episode(env, act, seed=seed, max_steps=steps)
    except (OSError, RuntimeError) as exc:
        raise InputError(f"render: {exc}".splitlines()[0]) from None
    finally:
        env.close()
    if trajectory is not None and result.record is not None:
        plot_trajectory(result.record, trajectory)
    return result


# ---------------------------------------------------------------------------------- train


def check_training_config(cfg: Any) -> None:
    """:func:`agents.config.check_training_config` (the trainer's own checks), as
    :class:`InputError`: called before ``--out`` is created, so that a train block that cannot
    run on this machine writes nothing."""
    from .config import check_training_config as trainer_checks
    from .errors import TrainingError

    try:
        trainer_checks(cfg)
    except TrainingError as exc:
        raise InputError(str(exc)) from None


@dataclass
class TrainingRun:
    """A checked training, ready to run: the scenario, its train config and the run folder
    (:func:`prepare_training` makes one; nothing is written until :meth:`run`)."""

    scenario: Any
    config: Any
    out: Path
    resume: bool = False
    checkpoint: dict[str, Any] | None = field(default=None, repr=False)
    """The checkpoint a resumed run continues from, once :meth:`run` has read it."""

    def run(
        self,
        progress: Callable[[dict[str, Any]], None] | None = None,
        on_start: Callable[[TrainingRun], None] | None = None,
        holder: str = "training",
        tensorboard: bool = True,
        warn: Callable[[str], None] | None = None,
    ) -> Any:
        """Train, holding the run folder's lock (its file names ``holder``), and return the
        :class:`agents.train.TrainResult`.

        A folder that holds checkpoints already needs ``resume``; a checkpoint that cannot be
        resumed is refused before anything is written (it is restored into throwaway objects
        first). ``tensorboard`` logs to ``OUT/tb`` (``warn`` is told when tensorboard is not
        importable). ``progress`` gets the trainer's dict after each update; ``on_start`` is
        called with this run once set-up errors are ruled out, just before the first update.
        """
        from .checkpoint import CheckpointError
        from .files import folder_lock
        from .train import TensorBoardLog, TrainingError, resume_checkpoint, train

        with folder_lock(self.out, holder):  # one training per run folder
            if self.out.exists() and not self.resume and any(self.out.glob("ckpt-*.pt")):
                raise TrainingError(f"--out {self.out}: holds checkpoints already; pass "
                                    "--resume or another --out")
            if self.resume:  # a checkpoint that cannot be resumed: before anything is written
                import torch

                from .modeling import build_model
                from .running_stats import RunningMeanStd
                from .train import restore_training_state

                try:
                    ckpt = resume_checkpoint(self.out, self.scenario, self.config)
                    scratch = build_model(self.scenario, self.config)  # a dry run
                    restore_training_state(ckpt, scratch,
                                           torch.optim.Adam(scratch.parameters()),
                                           RunningMeanStd())
                except (CheckpointError, TrainingError) as exc:
                    raise InputError(str(exc)) from None
                self.checkpoint = ckpt
            logger = None
            if tensorboard:
                try:
                    logger = TensorBoardLog(self.out / "tb")
                except ImportError:  # tensorboard is a dependency; keep training if broken
                    if warn is not None:
                        warn("tensorboard is not importable; logging to stdout only")
            try:
                return train(self.scenario, self.config, self.out, resume=self.resume,
                             checkpoint=self.checkpoint, progress=progress, logger=logger,
                             on_start=None if on_start is None else lambda: on_start(self))
            finally:
                if logger is not None:
                    logger.close()


def prepare_training(
    scenario: Any,
    out: Path | str | None = None,
    *,
    steps: int | None = None,
    seed: int | None = None,
    device: str | None = None,
    resume: bool = False,
    workers: int | None = None,
    ray_address: str | None = None,
    sets: Mapping[str, Any] | None = None,
) -> TrainingRun:
    """Load ``scenario`` with ``sets``, assemble its train config (the scenario's ``train:``
    block, then each argument given here) and check it (:func:`check_training_config`);
    nothing is written. ``out`` defaults to ``runs/SCENARIO``. :class:`InputError` naming the
    field at fault."""
    from pymunk_fair.scenario import ScenarioError

    from .config import train_config

    given = {"workers": workers, "ray_address": ray_address, "total_steps": steps,
             "seed": seed, "device": device}
    try:
        sc = _load(scenario, sets)
        cfg = train_config(sc, **{k: v for k, v in given.items() if v is not None})
    except ScenarioError as exc:
        raise scenario_error(scenario, exc) from None
    if ray_address is not None and not cfg.workers:
        raise InputError("--ray-address: needs --workers N (Ray workers) as well")
    check_training_config(cfg)
    run_dir = Path(out) if out is not None else Path("runs") / sc.name
    return TrainingRun(sc, cfg, run_dir, resume=resume)


def run_training(
    scenario: Any,
    out: Path | str | None = None,
    *,
    steps: int | None = None,
    seed: int | None = None,
    device: str | None = None,
    resume: bool = False,
    workers: int | None = None,
    ray_address: str | None = None,
    sets: Mapping[str, Any] | None = None,
    progress: Callable[[dict[str, Any]], None] | None = None,
    on_start: Callable[[TrainingRun], None] | None = None,
    tensorboard: bool = True,
) -> Any:
    """Train ``scenario`` into ``out`` as ``pymunk-fair train`` does and return the
    :class:`agents.train.TrainResult`: :func:`prepare_training`, then
    :meth:`TrainingRun.run`."""
    run = prepare_training(scenario, out, steps=steps, seed=seed, device=device, resume=resume,
                           workers=workers, ray_address=ray_address, sets=sets)
    return run.run(progress=progress, on_start=on_start, tensorboard=tensorboard)


# ----------------------------------------------------------------------------------- eval


def eval_protocol(
    protocol: str, base: Any, m: int, world_size: float | None, episode_length: int | None
) -> tuple[float | None, int | None]:
    """eval's (arena side, episode length) for m agents: ``world_size``/``episode_length``
    where given, else the paper protocol's (``protocol="paper"``) or the scenario's (None)."""
    if protocol != "paper":
        return world_size, episode_length
    from .protocols import paper_protocol

    size, length = paper_protocol(base.formation is not None, m)
    return (world_size if world_size is not None else size,
            episode_length if episode_length is not None else length)


def row_labels(checkpoints: Sequence[Path | str], given: str | Sequence[str] | None) -> list[str]:
    """eval's row labels: ``given`` (comma separated, one per checkpoint), else each
    checkpoint's file stem (a run folder's name), made unique with the parent folder where two
    clash."""
    if given is not None:
        text = given if isinstance(given, str) else ",".join(given)
        labels = [x.strip() for x in text.split(",")]
        if any(not x for x in labels):
            raise InputError(f"--label {text}: an empty label; expected one name per checkpoint")
        if len(labels) != len(checkpoints):
            raise InputError(
                f"--label {text}: {len(labels)} label{'s' if len(labels) != 1 else ''} for "
                f"{len(checkpoints)} checkpoint{'s' if len(checkpoints) != 1 else ''}; "
                "expected one per checkpoint, comma separated")
        twice = next((x for x in labels if labels.count(x) > 1), None)
        if twice is not None:
            raise InputError(f"--label {text}: {twice!r} given twice; each checkpoint needs "
                             "its own row")
        return labels
    paths = [Path(c) for c in checkpoints]
    stems = [(p.resolve().name if p.is_dir() else p.stem) or str(p) for p in paths]
    labels = [f"{p.resolve().parent.name}/{stem}" if stems.count(stem) > 1 else stem
              for p, stem in zip(paths, stems, strict=True)]
    seen: dict[str, int] = {}
    for i, x in enumerate(labels):  # the same checkpoint given twice
        seen[x] = seen.get(x, 0) + 1
        if seen[x] > 1:
            labels[i] = f"{x} #{seen[x]}"
    return labels


def _variant(payload: dict[str, Any], path: Path) -> str:
    """The paper variant a checkpoint was trained with (FEN, RA, OA, FA, FA+FR), else the
    checkpoint's file name: the ``model`` of eval's JSON rows."""
    from pymunk_fair.scenario import REWARD_VARIANTS, RewardConfig

    if payload.get("algorithm") == "fen":
        return "FEN"
    name = RewardConfig.model_validate(payload["scenario"].get("reward", {})).variant_name
    return name if name in REWARD_VARIANTS else Path(path).stem


def _file_part(label: str) -> str:
    """A label as part of a file name (FA+FR -> FApFR, a/b -> a_b)."""
    import re

    return re.sub(r"[^\w.-]+", "_", label.replace("+", "p"))


@dataclass
class Evaluation:
    """Checked checkpoints and evaluation scenarios, ready to run (:func:`prepare_evaluation`
    makes one): per checkpoint its label, path, policy, payload and base scenario."""

    loaded: list[tuple[str, Path, Any, dict[str, Any], Any]]
    agents: tuple[int, ...]
    episodes: int
    seed: int
    protocol: str
    world_size: float | None
    episode_length: int | None
    video: Path | None = None

    @property
    def total_episodes(self) -> int:
        """Episodes :meth:`run` plays: checkpoints x agent counts x episodes."""
        return len(self.loaded) * len(self.agents) * self.episodes

    def run(
        self,
        progress: Callable[[int], None] | None = None,
        on_row: Callable[[str, int], None] | None = None,
    ) -> list[dict[str, Any]]:
        """Evaluate every checkpoint at every agent count; one result dict per pair, in the
        order the checkpoints were given (``label``, ``model``: its reward variant,
        ``checkpoint``, ``protocol``, the summary and per-episode metrics). ``on_row(label,
        m)`` is called before each pair, ``progress(n)`` as episodes finish. With ``video``,
        one mp4 per pair is written there."""
        from pymunk_fair.scenario import ScenarioError

        from .evaluate import eval_scenario, evaluate_policy

        runs = []
        for name, ck, policy, payload, base in self.loaded:
            for m in self.agents:
                if on_row is not None:
                    on_row(name, m)
                size_m, length_m = eval_protocol(self.protocol, base, m, self.world_size,
                                                 self.episode_length)
                try:
                    res = evaluate_policy(policy, base, episodes=self.episodes,
                                          seed=self.seed, n_agents=m, world_size=size_m,
                                          episode_length=length_m, progress=progress)
                except ScenarioError as exc:
                    raise InputError(f"--agents {m}: {exc}") from None
                res["protocol"]["name"] = self.protocol
                res["label"] = name
                res["model"] = _variant(payload, ck)
                res["checkpoint"] = payload["path"]
                runs.append(res)
                if self.video is not None:
                    import pymunk_fair
                    from pymunk_fair.video import record_video

                    self.video.mkdir(parents=True, exist_ok=True)
                    sc = eval_scenario(base, m, size_m, length_m)
                    env = pymunk_fair.parallel_env(sc, render_mode="rgb_array")
                    record_video(env, policy, self.video / f"{_file_part(name)}-{m}agents.mp4",
                                 episodes=1, seed=self.seed)
                    env.close()
        return runs


def prepare_evaluation(
    checkpoints: Sequence[Path | str],
    *,
    scenario: str | None = None,
    agents: Sequence[int] = (3, 5, 7, 10),
    episodes: int = 100,
    seed: int = 0,
    protocol: str = "scenario",
    world_size: float | None = None,
    episode_length: int | None = None,
    labels: str | Sequence[str] | None = None,
    sets: Mapping[str, Any] | None = None,
    video: Path | None = None,
) -> Evaluation:
    """Load every checkpoint and check it against every evaluation scenario before the first
    episode runs. ``scenario`` evaluates on another scenario, with the observation block each
    model was trained with; ``protocol`` is ``scenario`` (its arena and episode length) or
    ``paper`` (:func:`agents.protocols.paper_protocol`), ``world_size``/``episode_length``
    override either. :class:`InputError` naming the checkpoint, scenario or count at fault."""
    from pymunk_fair.scenario import ScenarioError, load_scenario

    from .shipped import resolve_checkpoint

    if protocol not in ("scenario", "paper"):
        raise InputError(f"--protocol {protocol}: expected scenario or paper")
    names = row_labels(checkpoints, labels)
    for ck in checkpoints:  # a missing file is refused before torch is imported (2 s)
        try:
            resolve_checkpoint(ck)
        except FileNotFoundError as exc:
            raise InputError(str(exc)) from None

    from .checkpoint import CheckpointError, checkpoint_scenario
    from .evaluate import eval_scenario, with_observation_of
    from .policy import check_policy_fits, load_policy

    counts = tuple(agents)
    _one_torch_thread()
    loaded = []
    for name, ck in zip(names, checkpoints, strict=True):
        try:
            policy, payload = load_policy(ck)
            trained_on = checkpoint_scenario(payload)  # validated even with a scenario given
            # Another scenario keeps the observation the model was trained with.
            base = with_observation_of(trained_on, load_scenario(scenario)) if scenario \
                else trained_on
            base = base.override(**sets) if sets else base
            check_policy_fits(payload, base)
        except (CheckpointError, ScenarioError) as exc:
            raise InputError(str(exc)) from None
        for m in counts:
            try:
                eval_scenario(base, m, *eval_protocol(protocol, base, m, world_size,
                                                      episode_length))
            except ScenarioError as exc:
                raise InputError(f"--agents {m}: {exc}") from None
        loaded.append((name, Path(ck), policy, payload, base))
    return Evaluation(loaded, counts, episodes, seed, protocol, world_size, episode_length,
                      video)


def evaluate_checkpoints(
    checkpoints: Sequence[Path | str],
    *,
    scenario: str | None = None,
    agents: Sequence[int] = (3, 5, 7, 10),
    episodes: int = 100,
    seed: int = 0,
    protocol: str = "scenario",
    world_size: float | None = None,
    episode_length: int | None = None,
    labels: str | Sequence[str] | None = None,
    sets: Mapping[str, Any] | None = None,
    video: Path | None = None,
    progress: Callable[[int], None] | None = None,
) -> list[dict[str, Any]]:
    """Evaluate checkpoints as ``pymunk-fair eval`` does (no assignment, any free goal, greedy
    actions): :func:`prepare_evaluation`, then :meth:`Evaluation.run`. One result per
    checkpoint and agent count; :func:`agents.report.eval_tables` formats them as eval prints them."""
    return prepare_evaluation(
        checkpoints, scenario=scenario, agents=agents, episodes=episodes, seed=seed,
        protocol=protocol, world_size=world_size, episode_length=episode_length,
        labels=labels, sets=sets, video=video).run(progress=progress)

