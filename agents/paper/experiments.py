"""The paper's experiments as data: which runs to train and how to evaluate them.

An :class:`Experiment` is a list of runs (scenario, variant, seed, algorithm) and a list of
evaluations (agent counts, protocol, scenario). Nothing here trains or evaluates;
:mod:`agents.paper.reproduce` does, and :mod:`agents.paper.results_page` turns the results into tables.

Runs are identified by what is trained, not by which experiment asked for them: the ``example``
experiment reuses the ``nav`` runs of seed 0, so ``reproduce all`` trains each model once.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import PurePosixPath

from ..protocols import PAPER, PAPER_FORMATION, density_world_size

__all__ = [
    "EVAL_SEED",
    "EXPERIMENTS",
    "EvalSpec",
    "Experiment",
    "RunSpec",
    "experiment_names",
    "variant_slug",
]

#: Seed of every evaluation of ``reproduce`` (episode k is seeded EVAL_SEED + 1000 k). No
#: training choice was made on episodes of this seed; the training-time greedy evaluations use
#: 10_000 + the run seed.
EVAL_SEED = 100_000


def variant_slug(variant: str) -> str:
    """File-name form of a variant: ``FA+FR`` -> ``fafr``."""
    return variant.lower().replace("+", "")


@dataclass(frozen=True)
class RunSpec:
    """One training run: a folder ``group/slug-sSEED`` under the sweep's output folder."""

    group: str
    """Folder the run lives in (runs shared between experiments share a group)."""
    scenario: str
    """Bundled scenario the run trains on."""
    variant: str
    """Paper model: RA, OA, FA, FA+FR (reward.variant) or FEN."""
    seed: int
    """Training seed (envs, network initialisation, sampling)."""
    algorithm: str = "mappo"
    """mappo (agents.train) or fen (agents.fen)."""
    overrides: tuple[tuple[str, object], ...] = ()
    """Dotted scenario overrides of the experiment (beside the variant's)."""
    base: str | None = None
    """Folder (under the sweep's output folder, like :attr:`folder`) of the run whose final
    model this run starts from (``train.init_from``: fine-tuning); None: a random start."""

    @property
    def folder(self) -> PurePosixPath:
        return PurePosixPath(self.group) / f"{variant_slug(self.variant)}-s{self.seed}"

    @property
    def scenario_overrides(self) -> dict[str, object]:
        """Dotted scenario overrides that select the variant."""
        if self.algorithm == "fen":
            # FEN ignores the assignment's fairness; see fen.md
            return {"reward.variant": "FA", **dict(self.overrides)}
        return {"reward.variant": self.variant, **dict(self.overrides)}


@dataclass(frozen=True)
class EvalSpec:
    """One evaluation protocol, run on every finished run of an experiment."""

    name: str
    """Short name, used in file names (``eval-NAME.json``) and table captions."""
    agents: tuple[int, ...]
    """Agent counts m."""
    world_size: float | None = None
    """Arena side at the reference count; None: the scenario's own."""
    episode_length: int | None = None
    """Steps per episode; None: the scenario's own."""
    scenario: str | None = None
    """Scenario to evaluate on; None: the one the run was trained on."""
    density_from: int | None = None
    """For m above this count, grow the arena side by sqrt(m / density_from), so that agents
    per unit area stay those of density_from agents."""
    episodes: int = 100
    seed: int = EVAL_SEED
    kind: str = "metrics"
    """metrics: the paper's statistics over ``episodes`` episodes; example: one recorded
    episode (:data:`agents.paper.reproduce.EXAMPLE_EPISODE`) with its trajectory."""
    overrides: tuple[tuple[str, object], ...] = ()
    """Dotted scenario overrides of the evaluation episodes (a noise level, a communication
    range), applied after the observation block the model was trained with."""
    axis: str | None = None
    """For a grid of evaluations: the quantity the grid varies (``noise std``), shown on the
    page's x axis; None: not part of a grid."""
    level: float | None = None
    """This evaluation's value of ``axis``."""
    points: tuple[tuple[str, float], ...] = ()
    """Further (axis, level) points of grids this evaluation also stands for: the evaluation
    with every switch off is the origin of each grid of an experiment."""
    timed: bool = False
    """Record the wall time of the evaluation and its env steps (``timing`` in the JSON)."""
    batch_envs: int = 50
    """Episodes played at once (one vector env); fewer for very large teams, whose
    observations take memory in proportion to the envs batched (results do not depend on
    it: episode k is seeded on its own)."""

    def grid_points(self) -> tuple[tuple[str, float], ...]:
        """Every (axis, level) point of a grid this evaluation stands for."""
        own = ((self.axis, float(self.level)),) if self.axis is not None and \
            self.level is not None else ()
        return own + tuple((a, float(v)) for a, v in self.points)

    def world_size_for(self, m: int, base: float) -> float:
        """Arena side for m agents; ``base``: the protocol's (or the scenario's) side."""
        size = self.world_size if self.world_size is not None else base
        return density_world_size(size, m, self.density_from)

    @property
    def caption(self) -> str:
        size = f"{self.world_size:g} x {self.world_size:g} arena" if self.world_size else \
            "the training arena"
        steps = f"{self.episode_length}-step episodes" if self.episode_length else \
            "the training episode length"
        grow = (f"; above {self.density_from} agents the arena grows to keep the density of "
                f"{self.density_from}") if self.density_from else ""
        on = f" on {self.scenario}" if self.scenario else ""
        changed = "".join(f", {k}={v}" for k, v in self.overrides)
        return f"{size}, {steps}{grow}{on}{changed}"


@dataclass(frozen=True)
class Experiment:
    """A named experiment: the runs it needs (per seed) and how they are evaluated."""

    name: str
    description: str
    scenario: str
    variants: tuple[str, ...]
    evals: tuple[EvalSpec, ...]
    algorithm: str = "mappo"
    group: str | None = None
    """Run folder group (default: the experiment's name)."""
    seeds_override: tuple[int, ...] | None = None
    """Fixed seeds (the example uses seed 0 only); None: 0 .. seeds-1."""
    paper_table: str | None = None
    """Key of :data:`agents.paper.paper_results.PAPER_TABLES` this experiment reproduces."""
    notes: tuple[str, ...] = field(default_factory=tuple)
    overrides: tuple[tuple[str, object], ...] = ()
    """Dotted scenario overrides every run of the experiment trains with."""
    ships_models: bool = True
    """Whether its seed-0 models are the ones shipped under ``models/``."""
    page: str = "paper"
    """Which generated page shows it: ``paper`` (docs/results.md, the paper's experiments),
    ``beyond`` (docs/beyond.md, the experiments the paper left as future work) or ``part``
    (runs that another experiment reuses and shows, such as ``measures-jain``)."""
    runs_label: str = ""
    """How the beyond page names this experiment's own runs beside the reused ones
    (``trained under noise 0.1``; reused runs are ``trained clean``)."""
    reuses: tuple[tuple[str, tuple[str, ...]], ...] = ()
    """(experiment, variants): runs of another experiment that get this one's evaluations too
    (the clean-trained nav models evaluated under noise), trained once for both."""
    reuse_label: str = "trained clean"
    """How the beyond page names reused runs whose experiment has no ``runs_label``."""
    tunes: str | None = None
    """An experiment whose run of the same variant and seed each of this one's runs starts
    from (fine-tuning, :attr:`RunSpec.base`); the sweep trains that run first."""
    goal_reference: str | None = None
    """The model (a label of the beyond page) whose F the scale goals compare this
    experiment's own FA+FR runs with when it has no OA runs of its own."""

    def runs(self, seeds: int, variants: tuple[str, ...] | None = None) -> list[RunSpec]:
        """The runs of seeds 0 .. seeds-1 (or the fixed seeds), optionally only ``variants``:
        the reused experiments' runs first, then this experiment's own."""
        chosen = self.seeds_override if self.seeds_override is not None else tuple(range(seeds))
        group = self.group or self.name
        reused = [spec for name, kept in self.reuses
                  for spec in EXPERIMENTS[name].runs(seeds, kept)
                  if variants is None or spec.variant in variants]
        def base(variant: str, seed: int) -> str | None:
            if self.tunes is None:
                return None
            tuned = EXPERIMENTS[self.tunes]
            return str(RunSpec(tuned.group or tuned.name, tuned.scenario, variant, seed).folder)

        return reused + [RunSpec(group, self.scenario, v, s, self.algorithm, self.overrides,
                                 base(v, s))
                         for s in chosen for v in self.variants
                         if variants is None or v in variants]

    @property
    def all_variants(self) -> tuple[str, ...]:
        """The models of its own runs and of the runs it reuses."""
        names = [v for _, kept in self.reuses for v in kept] + list(self.variants)
        return tuple(dict.fromkeys(names))


NAV_COUNTS = (3, 5, 7, 10)
NAV_VARIANTS = ("RA", "OA", "FA", "FA+FR")
FORMATION_VARIANTS = ("OA", "FA", "FA+FR")
FORMATION_SHAPES = ("circle", "line", "arrow", "infinity")
#: Agents the formation experiments train with. The paper trains every model with 3; on a
#: ring of radius 0.5 the slots of 3 agents are 0.87 apart and those of 10 only 0.31, and
#: 3-agent models do not learn to finish 0.31 from a finished neighbour (docs/formations.md,
#: "Training with 5 agents"), so the formation models train on 5 slots.
FORMATION_TRAINING_AGENTS = 5
FORMATION_TRAINING = (("agents.count", FORMATION_TRAINING_AGENTS),)
#: The second episode set: the paper protocol's counts on episodes seeded CHECK_SEED +
#: 1000 k, to measure how often a cell of it falls inside the first set's interval.
CHECK_SEED = 500_000
CHECK = EvalSpec("check", NAV_COUNTS, seed=CHECK_SEED, **PAPER)
FORMATION_EVALS = (
    EvalSpec("paper", NAV_COUNTS, **PAPER_FORMATION),
    EvalSpec("training", NAV_COUNTS),
    *(EvalSpec(f"{shape}-paper", (5,), scenario=f"formation-{shape}", **PAPER_FORMATION)
      for shape in FORMATION_SHAPES),
    EvalSpec("check", NAV_COUNTS, seed=CHECK_SEED, **PAPER_FORMATION),
)

#: Sensor-noise levels of the ``noise`` experiment: one standard deviation (world units, and
#: world units per second for velocities) on all four observed parts at once.
NOISE_LEVELS = (0.0, 0.05, 0.1, 0.2, 0.4)
#: The level the noise-trained models train at.
NOISE_TRAINING_LEVEL = 0.1
NOISE_PARTS = ("ego_position", "ego_velocity", "relative_position", "relative_velocity")
BEYOND_COUNTS = (3, 10)
#: The beyond experiments' evaluation with every switch off (the paper protocol at m = 3, 10):
#: one name, so a run reused by several of them is evaluated once.
BEYOND = EvalSpec("beyond", BEYOND_COUNTS, **PAPER)
#: The ``comm`` grids. The nav scenarios sense other agents within 1 (the sensing radius), so
#: a communication range of 1 keeps every link: the evaluation with everything off stands for
#: range 1, drop probability 0 and delay 0.
COMM_RANGES = (0.0, 0.25, 0.5)
COMM_DROPS = (0.25, 0.5, 1.0)
COMM_DELAYS = (1, 3, 10)
COMM_TRAINING_DROP = 0.5
#: The fairness measures of the ``measures`` experiment besides the paper's cv.
MEASURES = ("jain", "gini", "maxmin")
#: Agent counts of the ``scale`` experiment (arena grown to keep the density of 10).
SCALE_COUNTS = (20, 50, 100)
SCALE_LARGEST = 200
#: ``observation.max_nodes`` of the scale evaluations: at the density of 10 no graph comes
#: near it (the largest seen held 28 nodes), so it changes no result (each evaluation
#: records ``graphs_cut``, the graphs it did cut), and the padded graph arrays stay small
#: instead of growing with every entity.
SCALE_MAX_NODES = 48
SCALE_CAP = (("observation.max_nodes", SCALE_MAX_NODES),)
#: The evaluations of ``scale`` and ``scale-tuned``: the small-team check, the timed large
#: teams (arena grown to keep the density of 10), and the largest ones again in 100-step
#: episodes, twice the paper's 50: how much of what large teams miss is time.
SCALE_EVALS = (
    BEYOND,
    EvalSpec("scale", SCALE_COUNTS, density_from=10, timed=True, **PAPER, overrides=SCALE_CAP),
    EvalSpec(f"scale-{SCALE_LARGEST}", (SCALE_LARGEST,), density_from=10, batch_envs=25,
             timed=True, **PAPER, overrides=SCALE_CAP),
    EvalSpec("scale-long", (100, SCALE_LARGEST), density_from=10, world_size=3.0,
             episode_length=100, batch_envs=25, overrides=SCALE_CAP),
)
#: The ``scale-tuned`` runs: agents (and goals) in the 3 x 3 arena, and env steps of tuning.
SCALE_TUNING_AGENTS = 10
SCALE_TUNING_STEPS = 480_000
SCALE_TUNING_OVERRIDES: tuple[tuple[str, object], ...] = (
    ("agents.count", SCALE_TUNING_AGENTS), ("goals.count", SCALE_TUNING_AGENTS),
    ("world.size", 3.0), ("episode.length", 50), ("train.total_steps", SCALE_TUNING_STEPS))
#: The fairness reward (lambda, tau0) of ``scale-frontier``: of the frontier's points, the
#: one whose FA+FR models keep the highest S with 10 agents while gaining F over OA.
SCALE_FRONTIER_REWARD = (2.0, 7.0)
#: The ``frontier`` grid of the fairness reward's scale lambda and shift tau0. lambda = 0 is
#: FA (the fairness term vanishes, whatever tau0) and (1, 5) is the paper's FA+FR: both are
#: the nav runs, reused.
FRONTIER_LAMBDAS = (0.0, 0.25, 0.5, 1.0, 2.0, 4.0)
FRONTIER_SHIFTS = (3.0, 5.0, 7.0)
PAPER_REWARD = (1.0, 5.0)


def frontier_part(lam: float, shift: float) -> str:
    """Name of the experiment that trains FA+FR with fairness reward (lambda, tau0)."""
    return f"frontier-l{lam:g}-t{shift:g}"


def frontier_points() -> list[tuple[float, float, str, str]]:
    """Every (lambda, tau0) point of the frontier with the experiment and variant whose
    runs stand for it: the nav FA runs for lambda 0, the nav FA+FR runs for the paper's
    point, a part ``frontier-l*-t*`` for the others."""
    points = []
    for lam in FRONTIER_LAMBDAS:
        for shift in FRONTIER_SHIFTS:
            if lam == 0.0:
                if shift == FRONTIER_SHIFTS[0]:
                    points.append((lam, shift, "nav", "FA"))
            elif (lam, shift) == PAPER_REWARD:
                points.append((lam, shift, "nav", "FA+FR"))
            else:
                points.append((lam, shift, frontier_part(lam, shift), "FA+FR"))
    return points


def noise_overrides(level: float) -> tuple[tuple[str, object], ...]:
    """Dotted overrides that put ``level`` on every observed part."""
    return tuple((f"observation.noise.{part}", level) for part in NOISE_PARTS)


EXPERIMENTS: dict[str, Experiment] = {
    e.name: e
    for e in (
        Experiment(
            name="nav",
            description="Goal coverage: RA, OA, FA and FA+FR trained on nav3, evaluated with 3 "
                        "to 10 agents (and 20, 50 in an arena grown to keep the 10-agent density)",
            scenario="nav3",
            variants=NAV_VARIANTS,
            evals=(
                EvalSpec("paper", NAV_COUNTS + (20, 50), density_from=10, **PAPER),
                EvalSpec("training", NAV_COUNTS),
                CHECK,
            ),
            paper_table="nav",
        ),
        Experiment(
            name="walls",
            description="Congestion: the four variants trained on nav3-walls (two random walls), "
                        "evaluated with 3 to 10 agents",
            scenario="nav3-walls",
            variants=NAV_VARIANTS,
            evals=(EvalSpec("paper", NAV_COUNTS, **PAPER), EvalSpec("training", NAV_COUNTS),
                   CHECK),
        ),
        Experiment(
            name="formation",
            description="Formation: OA, FA and FA+FR trained on a circle with 5 agents, each "
                        "observing its position in a central min-sum assignment (the "
                        "reference's target), evaluated on the circle with 3 to 10 agents and "
                        "on line, arrow and infinity with 5",
            scenario="formation-circle",
            variants=FORMATION_VARIANTS,
            overrides=FORMATION_TRAINING,
            evals=FORMATION_EVALS,
            paper_table="formation",
        ),
        Experiment(
            name="formation-nearest",
            description="Formation as the paper's text says: each agent observes the nearest "
                        "free expected position (no central assignment)",
            scenario="formation-circle",
            variants=FORMATION_VARIANTS,
            overrides=FORMATION_TRAINING + (("observation.formation_target", "nearest_free"),),
            evals=FORMATION_EVALS,
            paper_table="formation",
            ships_models=False,
        ),
        Experiment(
            name="fen",
            description="The FEN baseline (Jiang & Lu 2019) trained on nav3, evaluated with 3 to "
                        "10 agents",
            scenario="nav3",
            variants=("FEN",),
            algorithm="fen",
            evals=(EvalSpec("paper", NAV_COUNTS, **PAPER), EvalSpec("training", NAV_COUNTS),
                   CHECK),
            paper_table="fen",
        ),
        Experiment(
            name="example",
            description="The paper's single-episode comparison: the four nav models (seed 0) on "
                        "one shared episode, one trajectory figure each",
            scenario="nav3",
            variants=NAV_VARIANTS,
            group="nav",
            seeds_override=(0,),
            evals=(EvalSpec("example", (3,), world_size=3.0, episode_length=50, episodes=1,
                            kind="example"),),
            paper_table="example",
        ),
        Experiment(
            name="noise",
            description="Sensor noise: the nav OA and FA+FR models trained clean, and the same "
                        f"trained under noise of {NOISE_TRAINING_LEVEL:g} on every observed "
                        "part, evaluated over a grid of noise levels with 3 and 10 agents",
            scenario="nav3",
            variants=("OA", "FA+FR"),
            overrides=noise_overrides(NOISE_TRAINING_LEVEL),
            reuses=(("nav", ("OA", "FA+FR")),),
            evals=tuple(EvalSpec(f"noise-{level:g}", BEYOND_COUNTS,
                                 overrides=noise_overrides(level), axis="noise std",
                                 level=level, **PAPER)
                        for level in NOISE_LEVELS),
            runs_label=f"trained under noise {NOISE_TRAINING_LEVEL:g}",
            ships_models=False,
            page="beyond",
        ),
        Experiment(
            name="comm",
            description="Limited communication: the nav OA and FA+FR models trained with full "
                        "communication, and the same trained with each agent link dropped "
                        f"with probability {COMM_TRAINING_DROP:g}, evaluated over grids of "
                        "communication range, drop probability and delay with 3 and 10 agents",
            scenario="nav3",
            variants=("OA", "FA+FR"),
            overrides=(("observation.communication.drop_probability", COMM_TRAINING_DROP),),
            reuses=(("nav", ("OA", "FA+FR")),),
            reuse_label="full communication",
            evals=(
                replace(BEYOND, points=(("communication range", 1.0), ("drop probability", 0.0),
                                        ("delay steps", 0.0))),
                *(EvalSpec(f"range-{r:g}", BEYOND_COUNTS, **PAPER,
                           overrides=(("observation.communication.range", r),),
                           axis="communication range", level=r) for r in COMM_RANGES),
                *(EvalSpec(f"drop-{p:g}", BEYOND_COUNTS, **PAPER,
                           overrides=(("observation.communication.drop_probability", p),),
                           axis="drop probability", level=p) for p in COMM_DROPS),
                *(EvalSpec(f"delay-{k}", BEYOND_COUNTS, **PAPER,
                           overrides=(("observation.communication.delay_steps", k),),
                           axis="delay steps", level=k) for k in COMM_DELAYS),
            ),
            runs_label=f"trained with drop {COMM_TRAINING_DROP:g}",
            ships_models=False,
            page="beyond",
        ),
        *(Experiment(
            name=f"measures-{measure}",
            description=f"FA+FR trained with the {measure} fairness reward (part of measures)",
            scenario="nav3",
            variants=("FA+FR",),
            overrides=(("reward.fairness", measure),),
            evals=(BEYOND,),
            runs_label=f"reward {measure}",
            ships_models=False,
            page="part",
        ) for measure in MEASURES),
        Experiment(
            name="measures",
            description="The fairness measure in the reward: FA+FR trained with the paper's "
                        "1/CV and with Jain's index, the Gini coefficient and the min/max "
                        "ratio, every model evaluated on every measure with 3 and 10 agents",
            scenario="nav3",
            variants=(),
            reuses=(("nav", ("FA+FR",)),
                    *((f"measures-{measure}", ("FA+FR",)) for measure in MEASURES)),
            reuse_label="reward cv",
            evals=(BEYOND,),
            ships_models=False,
            page="beyond",
        ),
        *(Experiment(
            name=frontier_part(lam, shift),
            description=f"FA+FR with fairness reward lambda {lam:g}, tau0 {shift:g} (part of "
                        "frontier)",
            scenario="nav3",
            variants=("FA+FR",),
            overrides=(("reward.fairness_lambda", lam), ("reward.fairness_shift", shift)),
            evals=(BEYOND,),
            runs_label=f"λ {lam:g}, τ0 {shift:g}",
            ships_models=False,
            page="part",
        ) for lam, shift, name, _ in frontier_points() if name != "nav"),
        Experiment(
            name="frontier",
            description="The fairness-efficiency frontier: FA+FR trained with the fairness "
                        "reward's scale λ in {" + ", ".join(f"{v:g}" for v in FRONTIER_LAMBDAS)
                        + "} and shift τ0 in {" + ", ".join(f"{v:g}" for v in FRONTIER_SHIFTS)
                        + "} (λ = 0 is FA), with OA and RA marked, evaluated with 3 and 10 "
                        "agents",
            scenario="nav3",
            variants=(),
            reuses=(("nav", ("RA", "OA", "FA", "FA+FR")),
                    *((name, (variant,)) for _, _, name, variant in frontier_points()
                      if name != "nav")),
            reuse_label="nav",
            evals=(BEYOND,),
            ships_models=False,
            page="beyond",
        ),
        Experiment(
            name="hetero",
            description="Heterogeneous agents: OA, FA and FA+FR trained on nav3-hetero (two "
                        "fast, light agents and one slow, heavy one), with the fairness of "
                        "distance, of time and of energy side by side, evaluated with 3 and 10 "
                        "agents",
            scenario="nav3-hetero",
            variants=("OA", "FA", "FA+FR"),
            evals=(BEYOND,),
            ships_models=False,
            page="beyond",
        ),
        Experiment(
            name="leader",
            description="Moving formations: the formation OA, FA and FA+FR models (trained on "
                        "a static circle) keeping a circle around a landmark that moves on a "
                        "circle, and around a scripted leader agent, with the tracking error "
                        "over time",
            scenario="formation-circle",
            variants=(),
            reuses=(("formation", FORMATION_VARIANTS),),
            reuse_label="static circle",
            evals=(
                # 50 episodes: a moving target costs an assignment per env and step.
                EvalSpec("moving", (3, 5), scenario="formation-circle-moving", episodes=50),
                EvalSpec("leader", (4, 6), scenario="formation-circle-leader", episodes=50),
            ),
            ships_models=False,
            page="beyond",
        ),
        Experiment(
            name="scale",
            description="Scale: the nav OA and FA+FR models (trained with 3 agents), and the "
                        "same trained with observation.first_goal uncontested, deployed "
                        f"with {', '.join(map(str, SCALE_COUNTS))} and {SCALE_LARGEST} agents "
                        "in an arena grown to keep the density of 10 agents, with the time per "
                        "env step",
            scenario="nav3",
            # Trained with slot 1 the nearest free goal that no sensed agent is nearer to: the
            # default slot 1 (the nearest free goal) sends every agent of a group to one goal,
            # and at 100 agents groups chase goal after goal until time runs out.
            variants=("OA", "FA+FR"),
            overrides=(("observation.first_goal", "uncontested"),),
            runs_label="slot 1 uncontested",
            reuses=(("nav", ("OA", "FA+FR")),),
            reuse_label="slot 1 nearest free",
            evals=SCALE_EVALS,
            ships_models=False,
            page="beyond",
        ),
        Experiment(
            name="scale-tuned",
            description="Scale after fine-tuning: the nav OA and FA+FR models (trained with 3 "
                        f"agents) trained on with {SCALE_TUNING_AGENTS} agents in the paper's "
                        f"3 x 3 arena and 50-step episodes ({SCALE_TUNING_STEPS:,} env steps "
                        "from each nav run's final model), deployed as in scale",
            scenario="nav3",
            # Large teams lose their success on goals that several unfinished agents chase;
            # 3 agents on 3 goals rarely meet such contests in training, 10 agents at the
            # density the scale protocol keeps meet them in every episode.
            variants=("OA", "FA+FR"),
            overrides=SCALE_TUNING_OVERRIDES,
            tunes="nav",
            runs_label=f"fine-tuned with {SCALE_TUNING_AGENTS}",
            reuses=(("nav", ("OA", "FA+FR")),),
            reuse_label="trained with 3",
            evals=SCALE_EVALS,
            ships_models=False,
            page="beyond",
        ),
        Experiment(
            name="scale-frontier",
            description="Scale with the frontier's fairness reward λ "
                        f"{SCALE_FRONTIER_REWARD[0]:g}, τ0 {SCALE_FRONTIER_REWARD[1]:g}: its "
                        "FA+FR models (trained with 3 agents) fine-tuned under that reward as "
                        "in scale-tuned, deployed as in scale beside the scale-tuned models",
            scenario="nav3",
            # On the frontier's m = 10 evaluations this reward keeps S above the paper's
            # FA+FR and OA with F at least the paper's FA+FR: the candidate to carry F to
            # large teams without giving up S.
            variants=("FA+FR",),
            overrides=(("reward.fairness_lambda", SCALE_FRONTIER_REWARD[0]),
                       ("reward.fairness_shift", SCALE_FRONTIER_REWARD[1]),
                       *SCALE_TUNING_OVERRIDES),
            tunes=frontier_part(*SCALE_FRONTIER_REWARD),
            runs_label=(f"λ {SCALE_FRONTIER_REWARD[0]:g}, τ0 {SCALE_FRONTIER_REWARD[1]:g}, "
                        f"fine-tuned with {SCALE_TUNING_AGENTS}"),
            reuses=((frontier_part(*SCALE_FRONTIER_REWARD), ("FA+FR",)),
                    ("scale-tuned", ("OA", "FA+FR"))),
            reuse_label=f"λ {SCALE_FRONTIER_REWARD[0]:g}, τ0 {SCALE_FRONTIER_REWARD[1]:g}",
            goal_reference=f"OA, fine-tuned with {SCALE_TUNING_AGENTS}",
            evals=SCALE_EVALS,
            ships_models=False,
            page="beyond",
        ),
    )
}


def experiment_names() -> list[str]:
    """Experiment names in the order ``all`` runs them."""
    return list(EXPERIMENTS)
