"""The results page, generated from a sweep's JSON: ``pymunk-fair reproduce --report``.

Reads every run folder of a sweep (``run.json``, ``result.json``, ``eval-*.json``) and writes a
Markdown page with the paper's tables, ours beside the paper's: for each metric the mean over
training seeds of the per-seed statistic the paper reports (median F, mean S, median T, median
D over 100 episodes), with a 95 % t-interval over seeds; the paper's headline comparisons
computed from ours; the goals met or missed; learning curves; violins. Nothing on the page is
typed by hand: rerun the command after new runs finish.
"""

from __future__ import annotations

import json
import math
import statistics
from collections import defaultdict
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

from .experiments import EXPERIMENTS, Experiment
from .paper_results import PAPER_HEADLINES, PAPER_TABLES

__all__ = ["SHIPPED_MODELS", "ResultsPage", "load_sweep", "update_readme", "write_results_page"]

#: The folder of the shipped models, beside the packages in the repository. The page names a
#: shipped model ``models/FILE`` and lists it when the file is in this folder.
SHIPPED_MODELS = Path(__file__).resolve().parents[2] / "models"
#: File name of the beyond-the-paper page, written beside the results page.
BEYOND_PAGE = "beyond.md"

STATS = (("fairness_median", "F", 1.0), ("success_mean", "S %", 100.0),
         ("time_median", "T", 1.0), ("distance_median", "D", 1.0))
SHAPE_STATS = (("shape_success_mean", "S % (shape)", 100.0),
               ("shape_time_median", "T (shape)", 1.0))
#: Formations, D and T at the first pass of the shape test (the reference code's measures).
PASS_STATS = (("pass_time_median", "T (first pass)", 1.0),
              ("pass_distance_median", "D (first pass)", 1.0))
#: Summary statistic -> (per-episode metric, reducer over episodes): what the bootstrap
#: recomputes from the episodes.
EPISODE_STAT = {
    "fairness_median": ("fairness", "median"),
    "success_mean": ("success_rate", "mean"),
    "time_median": ("time_fraction", "median"),
    "distance_median": ("total_distance", "median"),
    "shape_success_mean": ("shape_success", "mean"),
    "shape_time_median": ("shape_time_fraction", "median"),
    "pass_time_median": ("first_pass_time_fraction", "median"),
    "pass_distance_median": ("first_pass_distance", "median"),
    "fairness_jain_median": ("fairness_jain", "median"),
    "fairness_gini_median": ("fairness_gini", "median"),
    "fairness_maxmin_median": ("fairness_maxmin", "median"),
    "tracking_mean": ("tracking_error", "mean"),
    "fairness_time_median": ("fairness_time", "median"),
    "fairness_energy_median": ("fairness_energy", "median"),
    "energy_total_median": ("energy_total", "median"),
    "tracking_final_mean": ("tracking_error_final", "mean"),
}
#: Resamples of the bootstrap intervals; their generator's seed (the page is deterministic).
BOOTSTRAP_RESAMPLES = 2000
BOOTSTRAP_SEED = 0


# ------------------------------------------------------------------------------- loading


def load_sweep(out: Path) -> dict[str, Any]:
    """Every run under ``out``: ``{"runs": {folder: {...}}}`` with its config, training result
    and evaluations (``evals[name][m]`` = summary and episodes)."""
    runs: dict[str, Any] = {}
    for run_json in sorted(Path(out).glob("*/*/run.json")):
        folder = run_json.parent
        entry: dict[str, Any] = {"config": json.loads(run_json.read_text()), "evals": {}}
        result = folder / "result.json"
        entry["result"] = json.loads(result.read_text()) if result.is_file() else None
        entry["finished"] = (folder / "final.pt").is_file()
        for path in sorted(folder.glob("eval-*.json")):
            data = json.loads(path.read_text())
            entry["evals"][data["eval"]] = {
                "caption": data["caption"], "env_steps": data["env_steps"],
                "by_m": {r["protocol"]["agents"]: r for r in data["results"]},
            }
        runs[f"{folder.parent.name}/{folder.name}"] = entry
    return {"runs": runs}


def _runs_of(sweep: dict[str, Any], exp: Experiment) -> dict[str, list[dict[str, Any]]]:
    """Finished runs of an experiment by variant."""
    group = exp.group or exp.name
    out: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for entry in sweep["runs"].values():
        spec = entry["config"]["spec"]
        if spec["group"] == group and spec["scenario"] == exp.scenario and entry["finished"]:
            if exp.seeds_override is None or spec["seed"] in exp.seeds_override:
                out[spec["variant"]].append(entry)
    for entries in out.values():
        entries.sort(key=lambda e: e["config"]["spec"]["seed"])
    return out


# ------------------------------------------------------------------------------- statistics


def seed_interval(values: list[float]) -> tuple[float, float | None]:
    """Mean over seeds and the half-width of its 95 % t-interval (None for one seed)."""
    n = len(values)
    mean = sum(values) / n
    if n < 2:
        return mean, None
    from scipy.special import stdtrit  # the t quantile (scipy.stats takes 1 s to import)

    sd = math.sqrt(sum((v - mean) ** 2 for v in values) / (n - 1))
    return mean, float(stdtrit(n - 1, 0.975) * sd / math.sqrt(n))


def bootstrap_interval(per_seed: list[list[float]], reducer: str,
                       resamples: int = BOOTSTRAP_RESAMPLES,
                       seed: int = BOOTSTRAP_SEED) -> tuple[float, float, float]:
    """The cell's value and a 95 % interval from a two-level bootstrap over seeds x episodes.

    ``per_seed``: each training seed's per-episode values (equal counts, episode k of every
    seed played from the same start: the page evaluates every model on one episode set);
    ``reducer``: ``median`` or ``mean``, the statistic taken per seed. The value is the mean
    over seeds of each seed's statistic. Each resample draws the seeds with replacement and
    one set of episode indices with replacement, the same for every drawn seed (because the
    seeds share their episodes, an easy episode is easy for all of them: drawing episodes
    independently per seed would average that away and give too narrow an interval), and
    takes the same mean of statistics; the interval is the 2.5th and 97.5th percentile of
    the resamples. It spans both what another set of training seeds and what another set of
    episodes would give (with one seed, episodes only).
    """
    import numpy as np

    values = np.asarray(per_seed, dtype=np.float64)  # (S, E)
    reduce = np.median if reducer == "median" else np.mean
    value = _mean_of_statistics(values, reducer)
    rng = np.random.default_rng(seed)
    n_seeds, n_episodes = values.shape
    seeds = rng.integers(n_seeds, size=(resamples, n_seeds))
    episodes = rng.integers(n_episodes, size=(resamples, n_episodes))
    stats = reduce(values[seeds[..., None], episodes[:, None, :]], axis=2).mean(axis=1)
    lo, hi = np.percentile(stats, [2.5, 97.5])
    return value, float(lo), float(hi)


def second_set_interval(per_seed: list[list[float]], reducer: str,
                        resamples: int = BOOTSTRAP_RESAMPLES,
                        seed: int = BOOTSTRAP_SEED) -> tuple[float, float, float]:
    """The cell's value and a 95 % interval for the same cell measured again on a second,
    independent set of episodes of the same models (the same training seeds).

    That is a prediction interval, not the interval of :func:`bootstrap_interval`: two sets
    of episodes each carry their own sampling noise, so their cells differ by the difference
    of two independent draws, about sqrt(2) times one draw's spread, while a 95 % interval
    for the mean contains a second estimate only about 83 % of the time when episodes are
    the only noise (P(|Z1 - Z2| < 1.96) for independent standard normals). Each of
    ``resamples`` pairs draws two sets of episode indices with replacement (each set the same
    for every seed, as in :func:`bootstrap_interval`; the seeds held fixed); the interval is
    the value plus the 2.5th and 97.5th percentiles of the pairs' differences. A statistic
    that is constant over a seed's episodes (S of 100 %) gets a zero-width interval: no
    resample can show the rare miss a second set may have.
    """
    import numpy as np

    values = np.asarray(per_seed, dtype=np.float64)  # (S, E)
    reduce = np.median if reducer == "median" else np.mean
    value = _mean_of_statistics(values, reducer)
    rng = np.random.default_rng(seed)
    n_episodes = values.shape[1]
    draws = [reduce(values[:, rng.integers(n_episodes, size=(resamples, n_episodes))],
                    axis=2).mean(axis=0) for _ in range(2)]  # (S, R, E) -> (R,)
    lo, hi = np.percentile(draws[0] - draws[1], [2.5, 97.5])
    return value, value + float(lo), value + float(hi)


def _fmt_interval(value: float, lo: float, hi: float, digits: int) -> str:
    return f"{value:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"


def _episode_values(entries: list[dict[str, Any]], eval_name: str, m: int,
                    metric: str) -> list[list[float]]:
    """Each seed's per-episode values of ``metric`` (seeds without them are left out)."""
    out = []
    for e in entries:
        res = e["evals"].get(eval_name, {}).get("by_m", {}).get(m)
        if res is not None and res.get("episodes") and all(metric in x for x in res["episodes"]):
            out.append([x[metric] for x in res["episodes"]])
    return out


def cell_interval(entries: list[dict[str, Any]], eval_name: str, m: int, key: str,
                  scale: float, interval: str = "bootstrap") -> tuple[float, float, float] | None:
    """A table cell: the mean over seeds of ``key`` and its interval, scaled; None when no
    seed has the episodes (or their counts differ). ``interval``: ``bootstrap`` (over seeds
    x episodes, :func:`bootstrap_interval`) or ``second_set`` (:func:`second_set_interval`)."""
    metric, reducer = EPISODE_STAT[key]
    per_seed = _episode_values(entries, eval_name, m, metric)
    if not per_seed or len({len(v) for v in per_seed}) != 1:
        return None
    value, lo, hi = _interval(tuple(map(tuple, per_seed)), reducer, interval)
    return value * scale, lo * scale, hi * scale


@lru_cache(maxsize=4096)
def _interval(per_seed: tuple[tuple[float, ...], ...], reducer: str,
              interval: str) -> tuple[float, float, float]:
    """:func:`bootstrap_interval` or :func:`second_set_interval` of the same values computed
    once per page (the tables and the coverage line ask for the same cells)."""
    compute = second_set_interval if interval == "second_set" else bootstrap_interval
    return compute([list(v) for v in per_seed], reducer)


def cell_value(entries: list[dict[str, Any]], eval_name: str, m: int, key: str,
               scale: float) -> float | None:
    """A table cell's value alone (the mean over seeds of each seed's statistic), scaled; None
    as for :func:`cell_interval`."""
    import numpy as np

    metric, reducer = EPISODE_STAT[key]
    per_seed = _episode_values(entries, eval_name, m, metric)
    if not per_seed or len({len(v) for v in per_seed}) != 1:
        return None
    return _mean_of_statistics(np.asarray(per_seed, dtype=np.float64), reducer) * scale


def _mean_of_statistics(values: Any, reducer: str) -> float:
    """The mean over seeds of each seed's ``reducer`` (median or mean) of its episodes:
    ``values`` (S, E). The value of every cell, whichever interval comes with it."""
    import numpy as np

    return float((np.median if reducer == "median" else np.mean)(values, axis=1).mean())


def _fmt(mean: float, half: float | None, digits: int) -> str:
    if half is None:
        return f"{mean:.{digits}f}"
    return f"{mean:.{digits}f} ± {half:.{digits}f}"


def _cell_values(entries: list[dict[str, Any]], eval_name: str, m: int, key: str,
                 scale: float) -> list[float]:
    vals = []
    for e in entries:
        res = e["evals"].get(eval_name, {}).get("by_m", {}).get(m)
        if res is not None and key in res["summary"]:
            vals.append(res["summary"][key] * scale)
    return vals


def _table(exp: Experiment, by_variant: dict[str, list[dict]], eval_name: str,
           paper: dict[tuple, tuple] | None, rows: list[tuple[Any, int]],
           stats: tuple = STATS, row_label: str = "m") -> tuple[str, dict]:
    """A Markdown table, and {(row, variant, stat): mean} for the comparisons."""
    head = f"| {row_label} | model | seeds |"
    sep = "|---|---|---|"
    for _, name, _ in stats:
        head += f" {name} ours |" + (f" {name} paper |" if paper is not None else "")
        sep += "---|" + ("---|" if paper is not None else "")
    lines = [head, sep]
    means: dict[tuple, float] = {}
    for row_key, m in rows:
        for variant in exp.variants:
            entries = by_variant.get(variant, [])
            vals0 = _cell_values(entries, eval_name, m, stats[0][0], stats[0][2])
            if not vals0:
                continue
            line = f"| {row_key} | {variant} | {len(vals0)} |"
            for key, _, scale in stats:
                digits = 1 if scale == 100.0 else 2
                cell = cell_interval(entries, eval_name, m, key, scale)
                if cell is not None:
                    means[(row_key, variant, key)] = cell[0]
                    line += f" {_fmt_interval(*cell, digits)} |"
                else:
                    vals = _cell_values(entries, eval_name, m, key, scale)
                    if vals:  # (summaries without their episodes: the t-interval over seeds)
                        mean, half = seed_interval(vals)
                        means[(row_key, variant, key)] = mean
                        line += f" {_fmt(mean, half, digits)} |"
                    else:
                        line += " – |"
                if paper is not None:
                    ref = paper.get((row_key, variant))
                    idx = _paper_index(key)
                    line += f" {ref[idx]:.{digits}f} |" if ref is not None and idx is not None \
                        else " – |"
            lines.append(line)
    return "\n".join(lines), means


def _paper_index(key: str) -> int | None:
    """Which column of a paper row (F, S, T, D) a statistic is compared with: T and D
    measured either way are compared with the paper's T and D."""
    names = [s[0] for s in STATS]
    key = {"pass_time_median": "time_median", "pass_distance_median": "distance_median",
           "shape_success_mean": "success_mean"}.get(key, key)
    return names.index(key) if key in names else None


def coverage(by_variant: dict[str, list[dict]], eval_name: str, check_name: str,
             counts: tuple[int, ...], stats: tuple = STATS) -> dict[str, tuple[int, int, int]]:
    """How often the second episode set's cell (``check_name``: the same models on other
    episodes) lies inside an interval of ``eval_name``'s cell, per statistic's column name:
    (inside the bootstrap interval, inside the t-interval over seeds, inside the second-set
    interval of :func:`second_set_interval`, cells compared)."""
    out: dict[str, tuple[int, int, int, int]] = {}
    for key, name, scale in stats:
        inside = inside_t = inside_2 = total = 0
        for entries in by_variant.values():
            for m in counts:
                cell = cell_interval(entries, eval_name, m, key, scale)
                check = cell_value(entries, check_name, m, key, scale)
                if cell is None or check is None:
                    continue
                total += 1
                inside += cell[1] <= check <= cell[2]
                mean, half = seed_interval(_cell_values(entries, eval_name, m, key, scale))
                inside_t += half is not None and abs(check - mean) <= half
                _, lo2, hi2 = cell_interval(entries, eval_name, m, key, scale, "second_set")
                inside_2 += lo2 <= check <= hi2
        if total:
            out[name] = (inside, inside_t, inside_2, total)
    return out


def _pct(a: float, b: float) -> float | None:
    """``a`` relative to ``b`` in percent; None when ``b`` is 0 (a median F or D of 0, as a
    quick sweep of a few hundred steps can give), so that no ratio is made up."""
    return None if b == 0 else 100.0 * (a - b) / b


def _vs_paper(means: dict[tuple, float], paper: dict[tuple, tuple]) -> str | None:
    """One line: how far ours is from the paper, per metric, averaged over the table's rows
    that both have (relative for F, T, D; in points for S)."""
    parts = []
    for idx, (key, name, scale) in enumerate(STATS):
        diffs = []
        for (row, variant), ref in paper.items():
            ours = means.get((row, variant, key))
            diff = None if ours is None else (
                ours - ref[idx] if scale == 100.0 else _pct(ours, ref[idx]))
            if diff is not None:
                diffs.append(diff)
        if diffs:
            mean = sum(diffs) / len(diffs)
            unit = " points" if scale == 100.0 else " %"
            parts.append(f"{name.split()[0]} {mean:+.1f}{unit}")
    if not parts:
        return None
    return ("Ours minus the paper, mean over the rows both have: " + ", ".join(parts)
            + " (S in percentage points, the others relative).")


# ------------------------------------------------------------------------------- figures


def _learning_curves(exp: Experiment, by_variant: dict[str, list[dict]], path: Path) -> bool:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 4), layout="constrained")
    FigureCanvasAgg(fig)
    ax_s, ax_f = fig.subplots(1, 2)
    drew = False
    for variant in exp.variants:
        curves = [e["result"]["history"] for e in by_variant.get(variant, [])
                  if e.get("result") and e["result"].get("history")]
        if not curves:
            continue
        steps = sorted({h["env_steps"] for c in curves for h in c})
        for ax, key, scale in ((ax_s, "success_mean", 100.0), (ax_f, "fairness_median", 1.0)):
            mean, lo, hi = [], [], []
            for s in steps:
                vals = [h[key] * scale for c in curves for h in c if h["env_steps"] == s]
                mean.append(sum(vals) / len(vals))
                lo.append(min(vals))
                hi.append(max(vals))
            ax.plot(steps, mean, label=f"{variant} ({len(curves)} seeds)")
            ax.fill_between(steps, lo, hi, alpha=0.2)
        drew = True
    if not drew:
        return False
    ax_s.set(xlabel="env steps", ylabel="S % (greedy, training protocol)", title="success")
    ax_f.set(xlabel="env steps", ylabel="median F", title="fairness")
    for ax in (ax_s, ax_f):
        ax.grid(alpha=0.3)
    ax_s.legend(fontsize=8)
    fig.savefig(path, dpi=100)
    return True


def _violins(exp: Experiment, by_variant: dict[str, list[dict]], eval_name: str,
             counts: tuple[int, ...], path: Path) -> bool:
    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    keys = (("fairness", "F"), ("total_distance", "D"), ("success_rate", "S"))
    fig = Figure(figsize=(3.2 * len(counts), 8), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(keys), len(counts), squeeze=False)
    drew = False
    for col, m in enumerate(counts):
        for row, (key, label) in enumerate(keys):
            data, names = [], []
            for variant in exp.variants:
                eps = [ep[key] for e in by_variant.get(variant, [])
                       for ep in e["evals"].get(eval_name, {}).get("by_m", {}).get(m, {})
                       .get("episodes", []) if key in ep]
                if eps:
                    data.append(np.asarray(eps, dtype=float))
                    names.append(variant)
            ax = axes[row][col]
            if data:
                ax.violinplot(data, showmedians=True)
                ax.set_xticks(range(1, len(names) + 1), names, fontsize=8)
                drew = True
            ax.set_title(f"m={m}: {label}", fontsize=9)
            ax.grid(alpha=0.3)
    if drew:
        fig.savefig(path, dpi=90)
    return drew


# ------------------------------------------------------------------------------- sections


def _compute_line(by_variant: dict[str, list[dict]]) -> str:
    entries = [e for es in by_variant.values() for e in es if e.get("result")]
    if not entries:
        return ""
    wall = sum(e["result"]["wall_time_s"] for e in entries)
    steps = sum(e["result"]["env_steps"] for e in entries)
    from .reproduce import total_steps

    per = {total_steps(e["config"]) for e in entries}
    runs = f"{len(entries)} training run" + ("" if len(entries) == 1 else "s")
    threads = {_flatten(e["config"].get("train") or {}).get(key)
               for e in entries for key in ("torch_threads", "budget.torch_threads")} - {None}
    n_threads = next(iter(threads)) if len(threads) == 1 else None
    thread_text = ("" if n_threads is None else " (torch's default thread count)" if n_threads == 0
                   else " (one torch thread per run)" if n_threads == 1
                   else f" ({n_threads} torch threads per run)")
    return (f"Compute: {runs}, {steps:,} env steps in all "
            f"({', '.join(f'{p:,}' for p in sorted(per))} per run), {wall / 60:.0f} min of "
            f"training wall time{thread_text}.")


def _flatten(data: Any, prefix: str = "") -> dict[str, Any]:
    if not isinstance(data, dict):
        return {prefix.rstrip("."): data}
    out: dict[str, Any] = {}
    for key, value in data.items():
        out.update(_flatten(value, f"{prefix}{key}."))
    return out


def _default_train(algorithm: str) -> dict[str, Any] | None:
    try:
        if algorithm == "fen":
            from ..fen import FenConfig

            return _flatten(FenConfig().model_dump(mode="json"))
        from ..config import TrainConfig

        return _flatten(TrainConfig().model_dump(mode="json"))
    except Exception:  # noqa: BLE001 - the page states what it cannot compare
        return None


def _recorded_before(algorithm: str) -> dict[str, Any]:
    """The train fields a record without them is read with (:data:`agents.config.
    RECORDED_BEFORE`; MAPPO runs only)."""
    if algorithm == "fen":
        return {}
    from ..config import RECORDED_BEFORE

    return dict(RECORDED_BEFORE)


def _default_scenario(spec: dict[str, Any]) -> dict[str, Any] | None:
    try:
        from pymunk_fair.scenario import load_scenario

        sc = load_scenario(spec["scenario"], reward__variant=spec["variant"])
        data = sc.model_dump(mode="json")
    except Exception:  # noqa: BLE001 - FEN's variant, a scenario no longer bundled
        return None
    data.pop("train", None)
    return _flatten(data)


def _show(value: Any) -> str:
    return json.dumps(value) if not isinstance(value, str) else value


def _settings_line(exp: Experiment, by_variant: dict[str, list[dict]]) -> str:
    """What the runs trained with, read from their ``run.json``: the defaults and the bundled
    scenario, or the fields that differ (the seed and the step count are stated elsewhere)."""
    entries = [e for es in by_variant.values() for e in es]
    if not entries:
        return ""
    seeds = sorted({e["config"]["spec"]["seed"] for e in entries})
    per_run = {"seed", "budget.seed", "total_steps", "budget.total_steps"}
    differ: dict[tuple[str, str], int] = defaultdict(int)
    missing: dict[str, Any] = {}
    unchecked = False
    defaults = _default_train(exp.algorithm)
    before = _recorded_before(exp.algorithm)
    older: set[str] = set()  # fields read with the value of runs before they existed
    for e in entries:
        record = _flatten(e["config"].get("train") or {})
        for key, value in before.items():
            if key not in record:
                record[key] = value
                older.add(f"train.{key}")
        if defaults is None:
            unchecked = True
        else:
            for key, value in record.items():
                if key not in per_run and (key not in defaults or defaults[key] != value):
                    differ[(f"train.{key}", _show(value))] += 1
            for key, value in defaults.items():
                if key not in record and key not in per_run:
                    missing[f"train.{key}"] = value
        scenario = e["config"].get("scenario")
        bundled = _default_scenario(e["config"]["spec"]) if scenario else None
        if bundled is None:
            unchecked = unchecked or exp.algorithm != "fen"
            continue
        record = _flatten(scenario)
        record.pop("train", None)
        for key in sorted(set(record) | set(bundled)):
            if key.startswith("train.") or record.get(key) == bundled.get(key):
                continue
            if key in record:
                differ[(key, _show(record[key]))] += 1
            else:
                missing[key] = bundled[key]
    n = len(entries)
    seed_text = ", ".join(map(str, seeds))
    if differ:
        parts = [f"`{k}` = {v}" + ("" if c == n else f" ({c} of {n} runs)")
                 + (" (the runs predate the field)" if k in older else "")
                 for (k, v), c in sorted(differ.items())]
        text = ("Settings, from each run's `run.json`: the scenario of each model and the "
                "trainer's defaults ([training.md](training.md)) except " + ", ".join(parts)
                + f"; training seed{'s' if len(seeds) > 1 else ''} {seed_text}.")
    else:
        text = ("Settings, from each run's `run.json`: the bundled scenario with each model's "
                "`reward.variant` and the trainer's defaults ([training.md](training.md)); "
                f"training seed{'s' if len(seeds) > 1 else ''} {seed_text}.")
    if missing:
        text += (" Not in these records: " + ", ".join(
            f"`{k}`" + (f" (today's default: {_show(v)})" if v is not None else "")
            for k, v in sorted(missing.items())) + ".")
    if unchecked:
        text += " Some records could not be compared with the defaults."
    return text


#: The paper's navigation ordering: F(FA+FR) at least this multiple of F(OA).
FAIRNESS_GAIN = 1.15


def nav_goal_checks(means: dict[tuple, float], counts: tuple[int, ...],
                    success_targets: bool = True) -> list[dict[str, Any]]:
    """The paper's ordering at every m (and, in navigation, FA+FR's success targets), each as
    ``{"goal", "m", "value", "met", "shown"}``: ``means`` maps (m, variant, key) to a number
    (``fairness_median``, ``distance_median``, ``success_mean`` in percent); a goal whose
    numbers are missing (or a ratio to zero) is left out."""
    checks: list[dict[str, Any]] = []

    def get(m: int, v: str, k: str) -> float | None:
        return means.get((m, v, k))

    def add(goal: str, m: int, value: Any, met: bool, shown: str,
            bound: float | None = None, at_least: bool = True,
            parts: tuple[str, str | None, str] | None = None) -> None:
        check = {"goal": goal, "m": m, "value": value, "met": bool(met), "shown": shown}
        if bound is not None:  # a numeric goal: value >= bound (at_least) or value <= bound
            # parts: (numerator model, denominator model or None, statistic) of the value.
            check.update(bound=bound, at_least=at_least, parts=parts)
        checks.append(check)

    for m in counts:
        f_fr, f_oa = get(m, "FA+FR", "fairness_median"), get(m, "OA", "fairness_median")
        d_fr, d_oa = get(m, "FA+FR", "distance_median"), get(m, "OA", "distance_median")
        d_ra = get(m, "RA", "distance_median")
        if f_fr is not None and f_oa:  # no ratio to a zero median (a barely trained sweep)
            r = f_fr / f_oa
            add(f"F(FA+FR) ≥ {FAIRNESS_GAIN:g}·F(OA)", m, r, r >= FAIRNESS_GAIN, f"{r:.3f}×",
                FAIRNESS_GAIN, parts=("FA+FR", "OA", "fairness_median"))
        if d_fr is not None and d_oa:
            r = d_fr / d_oa
            add("D(FA+FR) ≤ 1.10·D(OA)", m, r, r <= 1.10, f"{r:.3f}×", 1.10, False,
                ("FA+FR", "OA", "distance_median"))
        if d_fr is not None and d_ra:
            r = d_fr / d_ra
            add("D(FA+FR) ≤ 0.90·D(RA)", m, r, r <= 0.90, f"{r:.3f}×", 0.90, False,
                ("FA+FR", "RA", "distance_median"))
        s = {v: get(m, v, "success_mean") for v in ("RA", "OA", "FA", "FA+FR")}
        if all(x is not None for x in s.values()):
            lowest = min(s, key=lambda v: s[v])
            add("S(RA) the lowest", m, lowest, lowest == "RA", f"lowest: {lowest}")
        target = {3: 99.0, 10: 96.0}.get(m) if success_targets else None
        if target is not None and s.get("FA+FR") is not None:
            add(f"S(FA+FR) ≥ {target:g} %", m, s["FA+FR"], s["FA+FR"] >= target,
                f"{s['FA+FR']:.1f} %", target, parts=("FA+FR", None, "success_mean"))
    return checks


def goal_value(goal: str, value: float) -> str:
    """A numeric goal's value as the pages show it: S in percent, a ratio with a ×."""
    return f"{value:.1f} %" if goal.startswith("S(") else f"{value:.3f}×"


def ratio_interval(num: list[list[float]], den: list[list[float]], reducer: str,
                   resamples: int = BOOTSTRAP_RESAMPLES,
                   seed: int = BOOTSTRAP_SEED) -> tuple[float, float, float]:
    """The ratio of two cells (each the mean over its seeds of each seed's statistic) and a
    95 % interval from the bootstrap of :func:`bootstrap_interval`, applied to both at once:
    each resample draws each model's seeds with replacement (they trained independently) and
    one set of episode indices for both (every model played the same episodes)."""
    import numpy as np

    a, b = np.asarray(num, dtype=np.float64), np.asarray(den, dtype=np.float64)
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"episode counts differ: {a.shape[1]} and {b.shape[1]}")
    reduce = np.median if reducer == "median" else np.mean
    rng = np.random.default_rng(seed)
    episodes = rng.integers(a.shape[1], size=(resamples, a.shape[1]))

    def resampled(values: Any) -> Any:
        seeds = rng.integers(values.shape[0], size=(resamples, values.shape[0]))
        return reduce(values[seeds[..., None], episodes[:, None, :]], axis=2).mean(axis=1)

    ratios = resampled(a) / resampled(b)
    lo, hi = np.percentile(ratios, [2.5, 97.5])
    value = _mean_of_statistics(a, reducer) / _mean_of_statistics(b, reducer)
    return float(value), float(lo), float(hi)


def goal_interval(check: dict[str, Any], by_variant: dict[str, list[dict[str, Any]]],
                  eval_name: str) -> tuple[float, float] | None:
    """The 95 % interval over seeds x episodes of a numeric goal's value (a ratio of two
    models' cells, or FA+FR's S in percent), or None where the episodes are missing."""
    if check.get("parts") is None:
        return None
    num, den, key = check["parts"]
    if den is None:
        got = cell_interval(by_variant.get(num, []), eval_name, check["m"], key, 100.0)
        return None if got is None else (got[1], got[2])
    metric, reducer = EPISODE_STAT[key]
    a = _episode_values(by_variant.get(num, []), eval_name, check["m"], metric)
    b = _episode_values(by_variant.get(den, []), eval_name, check["m"], metric)
    if not a or not b or len({len(v) for v in a + b}) != 1:
        return None
    _, lo, hi = ratio_interval(a, b, reducer)
    return lo, hi


def _nav_goals(means: dict[tuple, float], counts: tuple[int, ...],
               success_targets: bool = True,
               by_variant: dict[str, list[dict[str, Any]]] | None = None,
               eval_name: str = "paper") -> list[str]:
    """:func:`nav_goal_checks` as the page's table; with ``by_variant`` (the runs, with their
    episodes) also each numeric goal's 95 % interval and a line on the misses it explains."""
    checks = nav_goal_checks(means, counts, success_targets)
    if not checks:
        return []
    if by_variant is None:
        lines = ["| goal | m | ours | met |", "|---|---|---|---|"]
        return lines + [f"| {c['goal']} | {c['m']} | {c['shown']} | "
                        f"{'yes' if c['met'] else 'no'} |" for c in checks]
    lines = ["| goal | m | ours | 95 % interval | met |", "|---|---|---|---|---|"]
    inside: dict[bool, list[str]] = {True: [], False: []}
    for c in checks:
        got = goal_interval(c, by_variant, eval_name)
        shown = ""
        if got is not None:
            shown = f"[{goal_value(c['goal'], got[0])}, {goal_value(c['goal'], got[1])}]"
            if got[0] <= c["bound"] <= got[1]:
                inside[c["met"]].append(f"{c['goal']} at m = {c['m']}")
        lines.append(f"| {c['goal']} | {c['m']} | {c['shown']} | {shown} | "
                     f"{'yes' if c['met'] else 'no'} |")
    missed = [c for c in checks if not c["met"] and "bound" in c]
    if missed:
        near = inside[False]
        goals = f"{len(missed)} numeric goal{'s' if len(missed) != 1 else ''}"
        if not near:
            told = (f"Of the {goals} the means miss, none has the bound inside its interval: "
                    "the miss is larger than what other training seeds and episodes move.")
        else:
            told = (f"Of the {goals} the means miss, {len(near)} "
                    f"{'has' if len(near) == 1 else 'have'} the bound inside the interval "
                    f"({'; '.join(near)}): another set of training seeds and episodes could "
                    f"meet {'it' if len(near) == 1 else 'them'}.")
        met = inside[True]
        told += (f" Of the goals met, {len(met)} {'has' if len(met) == 1 else 'have'} the "
                 "bound inside the interval" + (f" ({'; '.join(met)})" if met else "") + ".")
        lines += ["", "Each interval comes from the bootstrap of the tables' intervals (over "
                  "training seeds × episodes; each model's seeds drawn on their own, the "
                  "episodes shared by all models). " + told]
    return lines


def _headlines(means: dict[tuple, float], counts: tuple[int, ...], a: str, b: str) -> str | None:
    """Relative change of F and D of model a against model b, per m and averaged over m (the
    ± is the 95 % t-interval over agent counts, as the paper's headline numbers)."""
    used, df, dd = [], [], []
    for m in counts:
        fa, fb = means.get((m, a, "fairness_median")), means.get((m, b, "fairness_median"))
        da, db = means.get((m, a, "distance_median")), means.get((m, b, "distance_median"))
        if None not in (fa, fb, da, db) and fb != 0 and db != 0:  # no ratio to a zero median
            used.append(m)
            df.append(_pct(fa, fb))
            dd.append(_pct(da, db))
    if not df:
        return None
    mf, hf = seed_interval(df)
    md, hd = seed_interval(dd)

    def signed(mean: float, half: float | None) -> str:
        return f"{mean:+.1f}" + ("" if half is None else f" ± {half:.1f}")

    per = ", ".join(f"m={m}: F {x:+.1f} %, D {y:+.1f} %" for m, x, y in zip(used, df, dd,
                                                                           strict=True))
    return (f"{a} vs {b} (ours, mean over m = {', '.join(map(str, used))}): "
            f"fairness {signed(mf, hf)} %, distance {signed(md, hd)} % ({per})")


def _shipped(by_variant: dict[str, list[dict]], exp: Experiment, eval_name: str,
             counts: tuple[int, ...]) -> list[str]:
    lines = []
    for variant in exp.variants:
        seed0 = [e for e in by_variant.get(variant, []) if e["config"]["spec"]["seed"] == 0]
        if not seed0 or eval_name not in seed0[0]["evals"]:
            continue
        ev = seed0[0]["evals"][eval_name]["by_m"]
        for m in counts:
            if m in ev:
                s = ev[m]["summary"]
                lines.append(f"| {m} | {variant} | {s['fairness_median']:.2f} | "
                             f"{100 * s['success_mean']:.1f} | {s['time_median']:.2f} | "
                             f"{s['distance_median']:.2f} |")
    if not lines:
        return []
    return ["| m | model | F | S % | T | D |", "|---|---|---|---|---|---|", *lines]


def model_file(exp: Experiment, variant: str) -> str:
    """Name of the shipped seed-0 model of an experiment's variant."""
    from .experiments import variant_slug

    return f"models/{exp.scenario}-{variant_slug(variant)}.pt"


def _seed0_model(exp: Experiment, by_variant: dict[str, list[dict]], variant: str,
                 out: Path, models: Path) -> str:
    """Where a variant's seed-0 model is: the shipped file (named ``models/FILE``) when
    ``models`` holds it, else the run folder's ``final.pt``."""
    shipped = model_file(exp, variant)
    if exp.ships_models and (models / Path(shipped).name).is_file():
        return shipped
    from .experiments import variant_slug

    group = next(iter(by_variant[variant]))["config"]["spec"]["group"]
    return (Path(out) / group / f"{variant_slug(variant)}-s0" / "final.pt").as_posix()


README_START = "<!-- nav-table: generated by pymunk-fair reproduce --report -->"
README_END = "<!-- nav-table: end -->"


def update_readme(out: Path, readme: Path) -> bool:
    """Replace the navigation table between the README's markers with the sweep's (paper
    protocol, m = 3..10, mean over seeds beside the paper). False when there is nothing to
    write (no nav runs or no markers)."""
    text = readme.read_text()
    if README_START not in text or README_END not in text:
        return False
    exp = EXPERIMENTS["nav"]
    by_variant = _runs_of(load_sweep(out), exp)
    if not by_variant:
        return False
    table, _ = _table(exp, by_variant, "paper", PAPER_TABLES["nav"],
                      [(m, m) for m in (3, 5, 7, 10)])
    head, rest = text.split(README_START, 1)
    _, tail = rest.split(README_END, 1)
    readme.write_text(f"{head}{README_START}\n{table}\n{README_END}{tail}")
    return True


@dataclass
class ResultsPage:
    """What :func:`write_results_page` wrote: the page, and whether the README's navigation
    table was refreshed (None: no README given; False: it has no markers or the sweep no
    navigation runs, and was left as it is)."""

    page: Path
    readme_updated: bool | None = None
    beyond: Path | None = None
    """The beyond-the-paper page written beside it (:data:`BEYOND_PAGE`)."""


def write_results_page(out: Path, page: Path | None = None, media: Path | None = None,
                       readme: Path | None = None,
                       models: Path = SHIPPED_MODELS) -> ResultsPage:
    """Generate the results page from the sweep in ``out`` (``pymunk-fair reproduce
    --report``) and, with ``readme``, refresh that README's navigation table
    (:func:`update_readme`).

    ``page`` defaults to ``OUT/results.md``, never the committed ``docs/results.md``; figures go
    to ``media`` (default: ``media/`` beside the page). ``models`` is the folder of the shipped
    models the page points to. :class:`agents.paper.reproduce.ReproduceError` when ``out`` is
    no folder or ``readme`` no file, before anything is written.
    """
    from .reproduce import ReproduceError

    out = Path(out)
    if not out.is_dir():
        raise ReproduceError(f"--out {out}: no such sweep folder; train one with "
                             "pymunk-fair reproduce EXPERIMENT --out FOLDER first")
    if readme is not None and not Path(readme).is_file():
        raise ReproduceError(f"--readme {readme}: no such file")
    page = Path(page) if page is not None else out / "results.md"
    page.parent.mkdir(parents=True, exist_ok=True)
    media = Path(media) if media is not None else page.parent / "media"
    _write_page(out, page, media, models)
    from .beyond_page import write_beyond_page

    beyond = write_beyond_page(out, page.parent / BEYOND_PAGE, media)
    return ResultsPage(page, None if readme is None else update_readme(out, Path(readme)),
                       beyond)


def _write_page(out: Path, page: Path, media: Path, models: Path) -> None:
    """:func:`write_results_page`'s page: the sweep in ``out`` to ``page``, figures to
    ``media``."""
    sweep = load_sweep(out)
    media.mkdir(parents=True, exist_ok=True)
    rel_media = Path("media") if media.parent == page.parent else media
    parts = [
        "# Results",
        "",
        f"This page is generated by `pymunk-fair reproduce --report --out "
        f"{Path(out).as_posix()} --page {Path(page).as_posix()}` from the JSON files of the "
        f"runs (run folders under `{Path(out).as_posix()}/`); do not edit it by hand.",
        "",
        "**How to read it.** Each training seed's model is evaluated on 100 episodes (episode "
        "k seeded `100000 + 1000 k`; no training choice was ever made on these episodes). For "
        "each seed we take the statistic the paper reports: the median F, the mean S, the "
        "median T and the median D over the episodes. A cell shows the mean of that statistic "
        "over the training seeds and, in brackets, its 95 % bootstrap interval over seeds × "
        "episodes: each of 2,000 resamples draws the training seeds with replacement and "
        "one set of 100 episode indices with replacement, the same indices for every drawn "
        "seed (every model plays the same 100 episodes, so an easy start is easy for all of "
        "them), and takes the same mean of statistics. The interval therefore covers both "
        "another set of training seeds and another set of evaluation episodes. Each "
        "experiment also evaluates every model on a second episode set (episodes seeded "
        "`500000 + 1000 k`, m = 3 to 10), and says how often that set's cell falls inside "
        "the first set's intervals. Evaluation follows the "
        "paper: no assignment, an agent finishes and is frozen on reaching any free goal, "
        "greedy actions.",
        "",
        "**Protocols.** The paper states neither the arena nor the episode length of its "
        "evaluations. *Paper protocol, navigation and walls*: a 3 × 3 arena with 50-step "
        "episodes. It was found by running the authors' evaluation script (which takes both "
        "from its command line) with their shipped weights: only there do they reproduce the "
        "paper's navigation table. *Paper protocol, formations*: a 2 × 2 arena with 50-step "
        "episodes. No formation weights ship, so it was found by a search over arenas, episode "
        "lengths and D/T rules with our OA models, on episodes of their own (the formation "
        "section shows it). Above 10 agents both grow the arena to keep the density of 10 "
        "agents. `pymunk-fair eval --protocol paper` applies them. *Training protocol*: the "
        "2 × 2 arena and 25-step episodes the models were trained in.",
        "",
        "**Why ours can differ from the paper.** Our world is pymunk rigid bodies with "
        "physical contacts, where the authors used MPE's soft contact forces; our "
        "observation follows the paper's definitions (occupancy η = clip(1 − d, 0, 1) for "
        "every goal, no goal-history id), not the authors' code; the paper's models trained "
        "for 5M env steps (RA 3M) with a 3-layer encoder and a GRU, ours for the budget "
        "stated per experiment ([training.md](training.md) measures that length, that depth "
        "and the GRU against our recipe, one change at a time); and the paper reports one "
        "seed per model with no interval.",
        "",
    ]
    missing = []
    for name, exp in EXPERIMENTS.items():
        if exp.page != "paper":
            continue  # the beyond page (agents.paper.beyond_page) shows it
        by_variant = _runs_of(sweep, exp)
        if not by_variant:
            missing.append(name)
            continue
        parts += [f"## `{name}`: {exp.description}", ""]
        if name == "example":
            parts += ["No training of its own: the seed-0 models of `nav` above.", ""]
            parts += _example_section(exp, by_variant, out, media, rel_media)
            continue
        compute = _compute_line(by_variant)
        if compute:
            parts += [compute, ""]
        settings = _settings_line(exp, by_variant)
        if settings:
            parts += [settings, ""]
        absent = [v for v in exp.variants if not by_variant.get(v)]
        if absent:
            parts += ["No finished runs yet for: " + ", ".join(absent) + ".", ""]
        paper = PAPER_TABLES.get(exp.paper_table) if exp.paper_table else None
        nav_means = None
        is_formation = exp.scenario.startswith("formation")
        if is_formation:
            parts += _formation_notes(exp, out)
        for ev in exp.evals:
            counts = ev.agents
            if ev.scenario is not None or ev.name == "check":
                continue  # the shapes table below gathers these; check: the coverage line
            rows = [(m, m) for m in counts]
            use_paper = paper if ev.name.startswith("paper") else None
            stats = STATS + (SHAPE_STATS + PASS_STATS if is_formation else ())
            table, means = _table(exp, by_variant, ev.name, use_paper, rows, stats)
            parts += [f"### {ev.name.capitalize()} protocol: {ev.caption}", ""]
            parts += [table, ""]
            if use_paper is not None:
                line = _vs_paper(means, use_paper)
                if line:
                    parts += [line, ""]
            if ev.name == "paper":
                nav_means = means
                check = next((e for e in exp.evals if e.name == "check"), None)
                if check is not None:
                    cov = _coverage_line(by_variant, check.agents, stats)
                    if cov:
                        parts += [cov, ""]
        shape_means: dict[tuple, float] = {}
        shape_keys: list[tuple[str, int]] = []
        if is_formation:
            shape_rows = [(e.scenario.split("-", 1)[1], e) for e in exp.evals if e.scenario]
            if shape_rows:
                section, shape_means = _shapes_section(exp, by_variant, shape_rows)
                parts += section
                shape_keys = [(shape, e.agents[0]) for shape, e in shape_rows]
        if nav_means and (exp.name in ("nav", "walls") or is_formation):
            counts = tuple(m for m in exp.evals[0].agents if m <= 10)
            heads = []
            if is_formation:
                h = _headlines(nav_means, counts, "FA+FR", "OA")
                if h:
                    heads += [f"- {h}. Paper: {PAPER_HEADLINES['circle_fafr_vs_oa']}."]
            else:
                for a, b, key in (("FA+FR", "OA", "fafr_vs_oa"), ("FA+FR", "RA", "fafr_vs_ra")):
                    h = _headlines(nav_means, counts, a, b)
                    if h:
                        heads += [f"- {h}. Paper: {PAPER_HEADLINES[key]}."]
            if heads:
                parts += ["### Headline comparisons (paper protocol)", "", *heads, ""]
            goals = []
            if exp.name in ("nav", "walls"):
                goals = _nav_goals(nav_means, counts, success_targets=exp.name == "nav",
                                   by_variant=by_variant)
            elif is_formation:
                goals = _formation_goals(nav_means, shape_means, shape_keys, counts)
            if goals:
                parts += ["### Goals (paper protocol, mean over seeds)", "", *goals, ""]
            if exp.name == "nav":
                parts += _ordering_seeds_section(out)
                parts += _assignment_gap_section(out)
            if is_formation and exp.name == "formation":
                ours = {("circle", m): nav_means[(m, "FA+FR", "distance_median")]
                        for m in counts if (m, "FA+FR", "distance_median") in nav_means}
                ours.update({(shape, m): shape_means[(shape, "FA+FR", "distance_median")]
                             for shape, m in shape_keys
                             if (shape, "FA+FR", "distance_median") in shape_means})
                parts += _distance_bound_section(out, ours)
        curve = media / f"curves-{name}.png"
        if _learning_curves(exp, by_variant, curve):
            parts += [f"![learning curves of {name}]({rel_media / curve.name})", "",
                      "Learning curves: greedy evaluations during training (training protocol, "
                      "episodes seeded 10000 + seed), mean over seeds with the min-max band.", ""]
        if exp.name == "walls":
            vio = media / "violins-walls.png"
            if _violins(exp, by_variant, "paper", exp.evals[0].agents, vio):
                parts += [f"![violins of walls]({rel_media / vio.name})", "",
                          "Per-episode F, D and S of every seed pooled, paper protocol.", ""]
        if exp.name == "fen":
            parts += _fen_readings_section(out)
        if exp.name in ("nav", "walls", "fen") or is_formation:
            shipped = _shipped(by_variant, exp, "paper",
                               tuple(m for m in exp.evals[0].agents if m <= 10))
            if shipped:
                files = ", ".join(f"`{_seed0_model(exp, by_variant, v, out, models)}`"
                                  for v in exp.variants if by_variant.get(v))
                parts += [
                    "### The seed-0 models", "",
                    f"{files}. Each row is reproduced exactly, on the machine that made "
                    "this page, by `pymunk-fair eval MODEL --agents 3,5,7,10 --episodes 100 "
                    "--seed 100000 --protocol paper`.", "", *shipped, ""]
    if missing:
        parts += ["## Not run yet", "",
                  "No finished runs for: " + ", ".join(f"`{m}`" for m in missing)
                  + ". `pymunk-fair reproduce NAME` trains and evaluates them.", ""]
    page.write_text("\n".join(parts).rstrip() + "\n")


def _coverage_line(by_variant: dict[str, list[dict]], counts: tuple[int, ...],
                   stats: tuple) -> str | None:
    """How often the second episode set's cells lie inside the paper table's intervals."""
    per = coverage(by_variant, "paper", "check", counts, stats)
    if not per:
        return None
    inside, inside_t, inside_2, total = (sum(v[i] for v in per.values()) for i in range(4))
    by_stat = "; ".join(f"{name} {a} of {n}" for name, (a, _, _, n) in per.items())
    by_stat_2 = "; ".join(f"{name} {c} of {n}" for name, (_, _, c, n) in per.items())
    return (f"**Intervals against a second episode set** (the same models on episodes seeded "
            f"`500000 + 1000 k`, m = {', '.join(map(str, counts))}): {inside} of {total} cells "
            f"({100 * inside / total:.0f} %) of the second set lie inside the bootstrap "
            f"intervals above ({by_stat}); {inside_t} of {total} "
            f"({100 * inside_t / total:.0f} %) would lie inside a 95 % t-interval over the "
            "training seeds on the first set alone. Those intervals are for the mean: they "
            "say where the cell's value lies, not where a second measurement of it falls. A "
            "second set of episodes carries noise of its own, so it lands inside a 95 % "
            "interval for the mean only about 80 % of the time when the episodes are most of "
            "the noise. The interval to check a second set against is the second-set "
            "interval (two sets of episode indices drawn for the same seeds, their "
            "resamples' differences added to the value): "
            f"{inside_2} of {total} ({100 * inside_2 / total:.0f} %) second-set cells lie "
            f"inside it ({by_stat_2}). The cells are not independent draws: every model of "
            "a row's m plays the same episodes, so a set of easier or harder starts moves all "
            "its models the same way, and misses come in blocks of one m. A statistic that "
            "every episode of a seed gives alike (S of 100 %) has a zero-width interval, so "
            "a second set's rare miss always lands outside it.")


def _fen_readings_section(out: Path) -> list[str]:
    """Which FEN behaviour the paper's row implies: the readings' table and what it shows."""
    path = Path(out) / "fen-readings.json"
    if not path.is_file():
        return []
    from .fen_readings import format_readings

    data = json.loads(path.read_text())
    readings = data["readings"]
    paper = PAPER_TABLES["fen"]
    # Per-agent path length of the paper's row (D / m) against our slowest reading's.
    per_agent = ", ".join(f"{paper[(m, 'FEN')][3] / m:.2f}" for m in (3, 5, 7, 10))
    slowest = min(readings, key=lambda k: readings[k]["3"]["distance_median"])
    low = readings[slowest]["3"]
    counts = ("3", "5", "7", "10")
    spread = min(100 * (max(r[m]["success_mean"] for m in counts)
                        - min(r[m]["success_mean"] for m in counts)) for r in readings.values())
    f_low = min(r[m]["fairness_median"] for r in readings.values() for m in counts)
    return [
        "### What the paper's FEN row implies", "",
        "The paper's FEN barely moves: D / m is "
        f"{per_agent} per agent at m = 3, 5, 7, 10 over a 50-step episode. Its F of about 1.0 "
        "to 1.1 means the spread of the agents' distances is as large as their mean (for "
        "instance, some agents move and the rest stay where they started), and its S is "
        "10.0 % at every m. `python -m agents.paper.fen_readings models/nav3-fen.pt` deploys our "
        "FEN model in every way the method allows, on episodes of their own (seeded "
        f"`{data['seed']} + 1000 k`), beside random-action policies that move only part of "
        "the time:", "",
        format_readings(data, paper), "",
        "No reading reproduces the row. The one that travels least "
        f"(`{slowest}`) covers D {low['distance_median']:.2f} at m = 3, "
        f"{low['distance_median'] / paper[(3, 'FEN')][3]:.1f}× the paper's, and every reading "
        f"spreads its distances more evenly than the paper's row (the lowest median F here is "
        f"{f_low:.2f}). In every reading S changes with m (by at least {spread:.1f} points "
        "between the counts), so S = 10.0 % at m = 3, 5, 7 and 10 alike comes from none of "
        "these behaviours. The paper's row fits a policy that hardly acts at all, which FEN as "
        "published (a controller choosing among trained sub-policies) does not give here, "
        "whichever sub-policy acts. We therefore keep FEN as published, deployed with its "
        "greedy controller, and report the gap.", ""]


def _formation_notes(exp: Experiment, out: Path) -> list[str]:
    """The formation section's notes: which target the agents observe, the D/T rules, and how
    the formation protocol was found (the search's table, when its JSON is in ``out``)."""
    overrides = dict(exp.overrides)
    target = overrides.get("observation.formation_target", "assigned")
    lines = []
    if target == "assigned":
        lines.append(
            "**Target observed**: `observation.formation_target: assigned` (the scenario "
            "files' default). Each agent's first goal slot is its expected position in a "
            "central min-sum assignment recomputed every step, as in the authors' code. This "
            "is a centralised signal at deployment. `formation-nearest` below trains the same "
            "models with the nearest free expected position, as the paper's text describes.")
    else:
        lines.append(
            "**Target observed**: `observation.formation_target: nearest_free`, the nearest "
            "free expected position, as the paper's text describes; no central assignment at "
            "deployment. Everything else is as in `formation` above.")
    lines += ["",
              "**S, T and D two ways.** *S %*, *T* and *D* are measured at finishing (an "
              "agent finishes and is frozen within 0.05 of a free expected position that "
              "passes the shape test). *S % (shape)* counts the agents whose position passes "
              "the shape's own test at the end; *T (shape)* is the start of the final run of "
              "steps on which every agent passes it. *T (first pass)* and *D (first pass)* stop "
              "each agent's clock and path length at its first pass of the shape test, as the "
              "authors' code measures them. The paper's T and D are shown beside both.", ""]
    search_file = Path(out) / "protocol-search-formation.json"
    if target == "assigned" and search_file.is_file():
        from .protocol_search import format_search

        search = json.loads(search_file.read_text())
        best = search["best"]
        lines += [
            "**How the formation protocol was found.** "
            f"`python -m agents.paper.protocol_search` evaluated the {len(search['runs'])} OA models "
            f"of this experiment at m = {', '.join(map(str, search['counts']))} on "
            f"{search['episodes']} episodes seeded `{search['seed']} + 1000 k` (used for "
            "nothing else), in every arena and episode length below, and scored each by the "
            "mean relative error of its median T and D (mean over the models) against the "
            "paper's OA rows. F is not scored: it is what a model learns, not a property of "
            f"the protocol. Chosen: a {best['world_size']:g} × {best['world_size']:g} arena, "
            f"{best['episode_length']}-step episodes, with T and D "
            f"{'at the first pass' if best['rule'] == 'first_pass' else 'at finishing'} "
            f"(mean error {100 * best['error']:.1f} %).", "",
            format_search(search), ""]
    options_file = Path(out) / "formation-options.json"
    if target == "assigned" and options_file.is_file():
        from .formation_options import format_options

        data = json.loads(options_file.read_text())
        lines += [
            "**The reference's other two rules, as options.** `python -m "
            "agents.paper.formation_options` deploys this experiment's seed-0 models with the ring "
            "turning at every step to the agents' smallest polar angle (`formation.phase: "
            "turning`) against the ring fixed at reset (our default), and on the line of "
            "length 0.8 × world size (`formation.length: arena`) against the fixed 1.6 (our "
            "default; the two agree in the 2 × 2 arena, so the line is measured in a 3 × 3 "
            f"one), {data['episodes']} episodes seeded `{data['seed']} + 1000 k`:", "",
            format_options(data), ""]
    return lines


def _ordering_seeds_section(out: Path) -> list[str]:
    """The goals counted over many evaluation sets for one model per variant
    (``nav-ordering-seeds.json``, written by ``python -m agents.paper.ordering_seeds``)."""
    path = Path(out) / "nav-ordering-seeds.json"
    if not path.is_file():
        return []
    from .ordering_seeds import FIRST_SET_SEED, format_ordering

    data = json.loads(path.read_text())
    models = ", ".join(f"`{m}`" for m in data["models"])
    first, last = data["seeds"][0], data["seeds"][-1]
    command = (f"python -m agents.paper.ordering_seeds {' '.join(data['models'])} --sets "
               f"{len(data['seeds'])} --episodes {data['episodes']} --agents "
               f"{','.join(map(str, data['agents']))} --out {path.as_posix()}")
    return [
        "### The goals on other sets of evaluation episodes", "",
        f"The goals above are means over training seeds on one set of episodes. "
        f"`python -m agents.paper.ordering_seeds` evaluates one model per variant ({models}) "
        f"on {len(data['seeds'])} further disjoint sets of {data['episodes']} episodes each "
        f"(paper protocol; set j's episode k seeded {FIRST_SET_SEED:,} + "
        f"{1000 * data['episodes']:,} j + "
        f"1000 k, from {first:,} to {last + 1000 * (data['episodes'] - 1):,}; none of them "
        "used for any choice) and counts the sets on which each goal holds, with the least, "
        f"median and largest value over the sets: `{command}`.", "", format_ordering(data), "",
        *_ordering_reading(data), *_ordering_margins(data)]


def _paper_goal_values(counts: list[int]) -> dict[tuple[str, int], float]:
    """The paper's own value of each numeric navigation goal, from its table."""
    means = {}
    for (m, variant), (f, s, _t, d) in PAPER_TABLES["nav"].items():
        means.update({(m, variant, "fairness_median"): f, (m, variant, "success_mean"): s,
                      (m, variant, "distance_median"): d})
    return {(c["goal"], c["m"]): c["value"] for c in nav_goal_checks(means, tuple(counts))
            if "bound" in c}


def _ordering_margins(data: dict[str, Any]) -> list[str]:
    """How far each goal's mean over the sets is from holding on almost every set, beside the
    paper's own value (:func:`agents.paper.ordering_seeds.goal_margins`)."""
    from .ordering_seeds import HOLD_SHARE, format_margins, goal_margins

    margins = goal_margins(data, _paper_goal_values(data["agents"]))
    if not margins:
        return []
    share = f"{100 * HOLD_SHARE:.0f} %"
    z_hold = statistics.NormalDist().inv_cdf(HOLD_SHARE)
    clear = [g for g in margins if g["z"] >= z_hold]
    with_paper = [g for g in margins if "paper" in g]

    def on_side(value: float, g: dict[str, Any]) -> bool:  # value at least as good as needed
        return value >= g["needed"] if g["at_least"] else value <= g["needed"]

    paper_clear = [g for g in with_paper if on_side(g["paper"], g)]
    paper_fail = [g for g in with_paper
                  if (g["paper"] < g["bound"] if g["at_least"] else g["paper"] > g["bound"])]
    names = "; ".join(f"{g['goal']} at m = {g['m']}" for g in clear) or "none"
    paper_names = "; ".join(f"{g['goal']} at m = {g['m']}" for g in paper_clear) or "none"
    return [
        "**How much margin each goal has.** From set to set only the episodes change, so the "
        "spread of a goal's value over the sets is what one set of "
        f"{data['episodes']} episodes can move it by. The table gives each numeric goal's "
        "mean and standard deviation over the sets and the margin of that mean over the "
        "goal's bound in standard deviations; a normal spread with that mean and deviation "
        "gives the sets expected to hold, beside the sets measured. The last columns give the "
        f"mean a model must reach for the goal to hold on {share} of sets of this size (the "
        f"bound plus {z_hold:.3f} standard deviations; for S the binomial spread, which "
        "narrows towards 100 %) and, where the paper's table gives the goal's numbers, the "
        "paper's own value, itself one model on one set of episodes.", "",
        format_margins(margins), "",
        f"Of these {len(margins)} goals, {len(clear)} "
        f"{'holds' if len(clear) == 1 else 'hold'} with that margin for these "
        f"models ({names}). The paper's own values reach the mean needed for "
        f"{len(paper_clear)} of the {len(with_paper)} it gives ({paper_names})"
        + (": a goal meant to hold on any set of evaluation episodes asks for a margin that "
           "the paper's numbers, too, mostly lack." if 2 * len(paper_clear) < len(with_paper)
           else ".")
        + (f" On its own single set the paper's table misses {len(paper_fail)} of them "
           "outright (" + "; ".join(f"{g['goal']} at m = {g['m']}: "
                                    f"{goal_value(g['goal'], g['paper'])}"
                                    for g in paper_fail) + ")." if paper_fail else ""), ""]


def _assignment_gap_section(out: Path) -> list[str]:
    """The fairness straight paths to the fair assignment would give, and the goals the models
    end on (``nav-assignment-gap.json``, written by ``python -m agents.paper.assignment_gap``)."""
    path = Path(out) / "nav-assignment-gap.json"
    if not path.is_file():
        return []
    from .assignment_gap import format_gap

    data = json.loads(path.read_text())
    command = (f"python -m agents.paper.assignment_gap {' '.join(data['models'])} --sets "
               f"{len(data['seeds'])} --play-sets {data['play_sets']} --episodes "
               f"{data['episodes']} --agents "
               f"{','.join(str(c['agents']) for c in data['cells'])} --out {path.as_posix()}")
    medians = [statistics.median(c["ratios"]) for c in data["cells"]]
    return [
        "### How much of the fair assignment the models realise", "",
        f"On the same {len(data['seeds'])} sets, `python -m agents.paper.assignment_gap` "
        "takes each episode's reset and matches the agents to the goals twice: by the min-sum "
        "(OA) and by the lexicographic min-max (FA) assignment. With every path the straight "
        "line to the matched goal, less the goal threshold, the first table gives F (median "
        "over a set's episodes) and the ratio F(FA) / F(OA) over the sets: the gain that "
        "agents going straight to the fair assignment of their starts would show, "
        f"{min(medians):.2f}–{max(medians):.2f}× at the median, against the 1.15× of the "
        f"paper's ordering; its last columns count the agents to which the two assignments "
        "give different goals and, of them, those that see their fair goal at the reset (in "
        "one of the ego vector's two goal slots, or within the sensing radius, as a node of "
        f"their graph). The second table plays each model on the first {data['play_sets']} "
        "sets and counts, of the agents that finish, those that finish on their goal of the "
        "reset's fair and of its min-sum assignment, and, of the agents to which the two give "
        f"different goals, which one they end on: `{command}`.", "", format_gap(data, FAIRNESS_GAIN),
        "", *_assignment_gap_reading(data)]


def _assignment_gap_reading(data: dict[str, Any]) -> list[str]:
    """One sentence: where the fair and min-sum goals differ, how often FA+FR and OA take the
    fair one."""
    labels = data["labels"]
    fafr = next((x for x in labels if x.endswith("fafr")), None)
    oa = next((x for x in labels if x.endswith("-oa")), None)
    if fafr is None or oa is None:
        return []

    def share(cell: dict[str, Any], label: str, key: str) -> float:
        t = cell["models"][label]
        return 100 * (t[key] - t["at_both"]) / max(t["differ"], 1)

    cells = data["cells"]
    fair = [share(c, fafr, "at_fair") for c in cells]
    opt = [share(c, fafr, "at_optimal") for c in cells]
    fair_oa = [share(c, oa, "at_fair") for c in cells]
    text = (f"Where the two assignments give an agent different goals, the FA+FR model ends "
            f"on the fair one for {', '.join(f'{x:.0f} %' for x in fair)} of its finishing "
            f"agents at m = {', '.join(str(c['agents']) for c in cells)} (the OA model: "
            f"{', '.join(f'{x:.0f} %' for x in fair_oa)}) and "
            f"on the min-sum one for {', '.join(f'{x:.0f} %' for x in opt)}.")
    if all(0 < f < o for f, o in zip(fair, opt, strict=True)):
        lo, hi = min(o / f for f, o in zip(fair, opt, strict=True)), max(
            o / f for f, o in zip(fair, opt, strict=True))
        text += (f" It takes the min-sum goal {lo:.1f} to {hi:.1f} times as often as the fair "
                 "one: the gain that straight paths to the fair assignment would give is there "
                 "in the geometry, and the decentralised policy, which sees no assignment, "
                 "realises a small part of it.")
    return [text, ""]


def _ordering_reading(data: dict[str, Any]) -> list[str]:
    """One sentence: the median F ratio over the sets beside the paper's own ratio."""
    medians = {g["m"]: g["median"] for g in data["goals"]
               if g["goal"].startswith("F(FA+FR)") and "median" in g}
    paper = PAPER_TABLES["nav"]
    ratios = {m: paper[(m, "FA+FR")][0] / paper[(m, "OA")][0] for m in medians
              if (m, "FA+FR") in paper and (m, "OA") in paper}
    if not medians or not ratios:
        return []
    ours = ", ".join(f"{medians[m]:.2f}× at m = {m}" for m in sorted(medians))
    theirs = ", ".join(f"{ratios[m]:.2f}×" for m in sorted(ratios))
    below = sorted(m for m, r in medians.items() if r < FAIRNESS_GAIN)
    if len(below) == len(medians):
        reading = (f"the fairness gain of these models over OA is below {FAIRNESS_GAIN:g} on a "
                   "typical set of episodes, not only on an unlucky one")
    elif below:
        reading = (f"on a typical set of episodes the gain is below {FAIRNESS_GAIN:g} at m = "
                   f"{', '.join(map(str, below))}")
    else:
        reading = (f"on a typical set of episodes the gain is at least {FAIRNESS_GAIN:g} at "
                   "every m")
    return [f"The median over the sets of F(FA+FR) / F(OA) is {ours}: {reading}. The paper's "
            f"own ratios, from its table, are {theirs} at the same m.", ""]


def _distance_bound_section(out: Path, ours: dict[tuple[str, int], float]) -> list[str]:
    """The straight-line bound on D beside the paper's D (``formation-distance-bound.json``,
    written by ``python -m agents.paper.distance_bound``)."""
    path = Path(out) / "formation-distance-bound.json"
    if not path.is_file():
        return []
    from .distance_bound import format_bounds

    data = json.loads(path.read_text())
    return [
        "**How far D can go down.** `python -m agents.paper.distance_bound` computes, on "
        f"these {data['episodes']} episodes (seeded `{data['seed']} + 1000 k`, "
        f"{data['world_size']:g} × {data['world_size']:g} arena), the least total "
        "straight-line distance that brings every agent within the goal threshold (0.05) "
        "of its own expected position (a min-sum matching). No episode in which every agent "
        "finishes travels less, so a paper D below the bound's median (marked) cannot be "
        "met within 10 % on these starts, and a paper D just above it means nearly "
        "straight paths.", "", format_bounds(data, ours), "", *_bound_ranges(data, ours)]


def _bound_ranges(data: dict[str, Any], ours: dict[tuple[str, int], float]) -> list[str]:
    """One sentence: the range of our FA+FR D and of the paper's D as multiples of the bound."""
    paper = [d / c["median"] for c in data["cells"] for d in c["paper_d"].values()]
    mine = [ours[(c["shape"], c["agents"])] / c["median"] for c in data["cells"]
            if (c["shape"], c["agents"]) in ours]
    if not paper or not mine:
        return []
    return [f"Our FA+FR D is {min(mine):.2f}–{max(mine):.2f}× the bound in every cell; the "
            f"paper's D ranges from {min(paper):.2f}× to {max(paper):.2f}× it, from below "
            "the straight-line total to several times it.", ""]


def _formation_goals(circle: dict[tuple, float], shapes: dict[tuple, float],
                     shape_keys: list[tuple[str, int]], counts: tuple[int, ...]) -> list[str]:
    """The formation goals: FA+FR S >= 98 % on the circle at every m and on each shape at
    m = 5 by both success measures; F(FA+FR) >= 1.05 F(OA) on the circle at m = 5; D within
    10 % of the paper's (both D measures)."""
    paper = PAPER_TABLES["formation"]
    paper_shapes = PAPER_TABLES["formation-shapes"]
    lines = ["| goal | where | ours | met |", "|---|---|---|---|"]

    def success(means: dict[tuple, float], row: Any, where: str) -> None:
        s = means.get((row, "FA+FR", "success_mean"))
        s_shape = means.get((row, "FA+FR", "shape_success_mean"))
        if s is None or s_shape is None:
            return
        ok = min(s, s_shape) >= 98.0
        lines.append(f"| S(FA+FR) ≥ 98 % by both measures | {where} | {s:.1f} % / "
                     f"{s_shape:.1f} % | {'yes' if ok else 'no'} |")

    for m in counts:
        success(circle, m, f"circle, m = {m}")
    for shape, m in shape_keys:
        if shape != "circle":  # (the circle at m = 5 is the row above: the same evaluation)
            success(shapes, shape, f"{shape}, m = {m}")
    f_fr, f_oa = circle.get((5, "FA+FR", "fairness_median")), circle.get((5, "OA",
                                                                          "fairness_median"))
    if f_fr is not None and f_oa:  # (no ratio to a zero median)
        r = f_fr / f_oa
        lines.append(f"| F(FA+FR) ≥ 1.05·F(OA) | circle, m = 5 | {r:.3f}× | "
                     f"{'yes' if r >= 1.05 else 'no'} |")
    for key, name in (("distance_median", "D at finishing"),
                      ("pass_distance_median", "D at first pass")):
        within = total = 0
        worst = 0.0
        for (m, variant), ref in paper.items():
            ours = circle.get((m, variant, key))
            if ours is None:
                continue
            total += 1
            err = abs(ours / ref[3] - 1.0)
            within += err <= 0.10
            worst = max(worst, err)
        if total:
            lines.append(f"| {name} within 10 % of the paper's | circle, every m and model | "
                         f"{within} of {total} cells (largest gap {100 * worst:.0f} %) | "
                         f"{'yes' if within == total else 'no'} |")
        within = total = 0
        for (shape, variant), ref in paper_shapes.items():
            ours = shapes.get((shape, variant, key))
            if ours is None:
                continue
            total += 1
            within += abs(ours / ref[3] - 1.0) <= 0.10
        if total:
            lines.append(f"| {name} within 10 % of the paper's | shapes, m = 5, every model | "
                         f"{within} of {total} cells | {'yes' if within == total else 'no'} |")
    return lines if len(lines) > 2 else []


def _shapes_section(exp: Experiment, by_variant: dict[str, list[dict]],
                    shape_rows: list[tuple[str, Any]]) -> tuple[list[str], dict[tuple, float]]:
    """The shapes table, and its means keyed (shape, variant, statistic)."""
    paper = PAPER_TABLES["formation-shapes"]
    lines_all: list[str] = []
    means: dict[tuple, float] = {}
    first = True
    for shape, ev in shape_rows:
        m = ev.agents[0]
        table, shape_means = _table(exp, by_variant, ev.name, paper, [(shape, m)],
                                    STATS + SHAPE_STATS + PASS_STATS, row_label="shape")
        means.update(shape_means)
        rows = table.splitlines()
        lines_all += rows if first else rows[2:]
        first = False
    return ["### Circle-trained models on every shape (5 agents, paper protocol)", "",
            "S % and T by expected position (an agent within 0.05 of a unique expected "
            "position, what the authors' evaluation computed) and by each shape's own test "
            "(S % (shape), T (shape); the paper's definitions); T and D also at the first "
            "pass of the shape test.", "", *lines_all, ""], means


def _example_section(exp: Experiment, by_variant: dict[str, list[dict]], out: Path,
                     media: Path, rel_media: Path) -> list[str]:
    from pymunk_fair.trajectory import plot_trajectory

    from .experiments import variant_slug
    from .reproduce import record_from_json

    lines = ["| model | F | S % | T | D | paper F | paper S % | paper T | paper D |",
             "|---|---|---|---|---|---|---|---|---|"]
    paper = PAPER_TABLES["example"]
    figs, caption = [], ""
    for variant in exp.variants:
        entries = by_variant.get(variant)
        if not entries:
            continue
        spec = entries[0]["config"]["spec"]
        path = out / spec["group"] / f"{variant_slug(variant)}-s0" / "eval-example.json"
        if not path.is_file():
            continue
        data = json.loads(path.read_text())
        caption, metrics = data["caption"], data["metrics"]
        fig = media / f"example-{variant_slug(variant)}.png"
        plot_trajectory(record_from_json(data["record"]), fig, size_in=4.0, dpi=100,
                        title=f"{variant}: F {metrics['fairness']:.2f}, "
                              f"D {metrics['total_distance']:.2f}")
        p = paper[("episode", variant)]
        lines.append(f"| {variant} | {metrics['fairness']:.2f} | {100 * metrics['success_rate']:.1f}"
                     f" | {metrics['time_fraction']:.2f} | {metrics['total_distance']:.2f} | "
                     f"{p[0]:.2f} | {p[1]:.1f} | {p[2]:.2f} | {p[3]:.2f} |")
        figs.append(f"![{variant}]({rel_media / fig.name})")
    if not figs:
        return ["No example episode recorded yet: `pymunk-fair reproduce example`.", ""]
    return [f"One shared episode ({caption}), each seed-0 model from the same start. The "
            "paper's episode is another one, so only the ordering compares.", "",
            *lines, "", " ".join(figs), ""]
