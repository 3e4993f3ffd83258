"""The page of the experiments beyond the paper (``docs/beyond.md``), generated from a sweep.

``pymunk-fair reproduce --report`` writes it beside the paper's results page. Every number is
computed from the run folders' JSON files, as on the results page: a cell is the mean over
training seeds of each seed's statistic (median F, mean S, median T, median D over 100
episodes) with a 95 % bootstrap interval over seeds x episodes
(:func:`agents.paper.results_page.bootstrap_interval`). Each experiment's section has its
tables, its figures and a list of findings, each finding a comparison read off the tables.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..report import node_cap_summary
from .experiments import EXPERIMENTS, SCALE_TUNING_AGENTS, EvalSpec, Experiment
from .results_page import (
    _compute_line,
    _episode_values,
    _runs_of,
    _settings_line,
    cell_interval,
    load_sweep,
)

__all__ = ["GRID_STATS", "model_runs", "write_beyond_page"]

#: The statistics of a grid's tables and figures: (summary key, column, scale, digits).
GRID_STATS = (("success_mean", "S %", 100.0, 1), ("fairness_median", "F", 1.0, 2),
              ("distance_median", "D", 1.0, 2), ("time_median", "T", 1.0, 2))

def model_runs(sweep: dict[str, Any], exp: Experiment) -> dict[str, list[dict[str, Any]]]:
    """Finished runs by model label, ``"VARIANT, LABEL"``: for the runs the experiment reuses
    the label is their experiment's ``runs_label`` or else ``exp.reuse_label`` (``"OA,
    trained clean"``); for its own, ``exp.runs_label`` (just the variant when it has none)."""
    out: dict[str, list[dict[str, Any]]] = {}
    for name, kept in exp.reuses:
        reused = EXPERIMENTS[name]
        by_variant = _runs_of(sweep, reused)
        for variant in kept:
            if by_variant.get(variant):
                out[f"{variant}, {reused.runs_label or exp.reuse_label}"] = by_variant[variant]
    own = _runs_of(sweep, exp)
    for variant in exp.variants:
        if own.get(variant):
            out[f"{variant}, {exp.runs_label}" if exp.runs_label else variant] = own[variant]
    return out


def _cell(entries: list[dict[str, Any]], eval_name: str, m: int, key: str, scale: float,
          digits: int) -> tuple[str, tuple[float, float, float] | None]:
    got = cell_interval(entries, eval_name, m, key, scale)
    if got is None:
        return "–", None
    value, lo, hi = got
    return f"{value:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]", got


Cells = dict[tuple[str, int, str], tuple[float, float, float]]


def _stat_table(first: list[str], rows: list[tuple[list[str], str, list[dict[str, Any]], str,
                                                   int]],
                stats: tuple[tuple[str, str, float, int], ...] | list) -> tuple[str, Cells]:
    """A markdown table: per row its first columns, then each of ``stats`` (summary key,
    column, scale, digits) with its interval. ``rows``: (first columns, model label, its runs,
    evaluation name, m). Returns the table and its cells, (label, m, column) -> (value, lo,
    hi)."""
    header = first + [c for _, c, _, _ in stats]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    cells: Cells = {}
    for lead, label, entries, eval_name, m in rows:
        row = list(lead)
        for key, column, scale, digits in stats:
            text, got = _cell(entries, eval_name, m, key, scale, digits)
            row.append(text)
            if got is not None:
                cells[(label, m, column)] = got
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines), cells


# ------------------------------------------------------------------------------- grids


def _grid_axes(exp: Experiment) -> dict[str, list[tuple[float, EvalSpec]]]:
    """The experiment's evaluation grids: axis name -> (level, evaluation) in level order."""
    axes: dict[str, list[tuple[float, EvalSpec]]] = {}
    for ev in exp.evals:
        for axis, level in ev.grid_points():
            axes.setdefault(axis, []).append((level, ev))
    return {axis: sorted(points, key=lambda p: p[0]) for axis, points in axes.items()}


def grid_cells(models: dict[str, list[dict[str, Any]]],
               points: list[tuple[float, EvalSpec]],
               counts: tuple[int, ...]) -> dict[tuple[str, int, str, float], tuple]:
    """Every cell of a grid: (model, m, stat column, level) -> (value, lo, hi)."""
    cells: dict[tuple[str, int, str, float], tuple] = {}
    for label, entries in models.items():
        for m in counts:
            for level, ev in points:
                for key, column, scale, _ in GRID_STATS:
                    got = cell_interval(entries, ev.name, m, key, scale)
                    if got is not None:
                        cells[(label, m, column, level)] = got
    return cells


def _grid_table(models: dict[str, list[dict[str, Any]]], axis: str,
                points: list[tuple[float, EvalSpec]], counts: tuple[int, ...]) -> str:
    return _stat_table(
        ["m", axis, "model", "seeds"],
        [([str(m), f"{level:g}", label, str(len(entries))], label, entries, ev.name, m)
         for m in counts for level, ev in points for label, entries in models.items()],
        GRID_STATS)[0]


def _grid_figure(cells: dict[tuple[str, int, str, float], tuple], models: list[str],
                 axis: str, levels: list[float], counts: tuple[int, ...], path: Path) -> bool:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    columns = [c for _, c, _, _ in GRID_STATS[:3]]
    fig = Figure(figsize=(4.0 * len(columns), 3.2 * len(counts)), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(counts), len(columns), squeeze=False)
    drew = False
    for row, m in enumerate(counts):
        for col, column in enumerate(columns):
            ax = axes[row][col]
            for label in models:
                pts = [(x, cells[(label, m, column, x)]) for x in levels
                       if (label, m, column, x) in cells]
                if not pts:
                    continue
                xs = [x for x, _ in pts]
                ax.plot(xs, [c[0] for _, c in pts], marker="o", label=label)
                ax.fill_between(xs, [c[1] for _, c in pts], [c[2] for _, c in pts], alpha=0.2)
                drew = True
            ax.set(xlabel=axis, ylabel=column, title=f"m = {m}: {column}")
            ax.grid(alpha=0.3)
    if not drew:
        return False
    axes[0][0].legend(fontsize=7)
    fig.savefig(path, dpi=90)
    return True


def _grid_findings(cells: dict[tuple[str, int, str, float], tuple], models: list[str],
                   axis: str, levels: list[float], counts: tuple[int, ...]) -> list[str]:
    """Findings read off a grid: how far each model falls from the lowest level to the
    highest, and, where a model of the same variant is reused and one trained on the grid's
    condition, which holds up better at the highest level."""
    if len(levels) < 2:
        return []
    low, high = levels[0], levels[-1]
    out = []
    for m in counts:
        parts = []
        for label in models:
            a, b = cells.get((label, m, "S %", low)), cells.get((label, m, "S %", high))
            fa, fb = cells.get((label, m, "F", low)), cells.get((label, m, "F", high))
            if a and b and fa and fb:
                parts.append(f"{label}: S {a[0]:.1f} → {b[0]:.1f} %, F {fa[0]:.2f} → "
                             f"{fb[0]:.2f}")
        if parts:
            out.append(f"m = {m}, {axis} {low:g} → {high:g}: " + "; ".join(parts) + ".")
    wander = [f"{label} at m = {m}" for m in counts for label in models
              if all(cells.get((label, m, c, lv)) for c in ("F", "D") for lv in (low, high))
              and cells[(label, m, "F", high)][0] > cells[(label, m, "F", low)][0]
              and cells[(label, m, "D", high)][0] > cells[(label, m, "D", low)][0]]
    if wander:
        out.append(f"F and D both rise from {axis} {low:g} to {high:g} for " + ", ".join(wander)
                   + ": every agent's path grows, so the higher F is agents wandering, not a "
                   "fairer split of the work.")
    variants = sorted({label.split(",")[0] for label in models})
    for m in counts:
        for variant in variants:
            pair = [label for label in models if label.split(",")[0] == variant]
            if len(pair) != 2:
                continue
            for level in (low, high):
                a, b = (cells.get((label, m, "S %", level)) for label in pair)
                if a and b:
                    overlap = _overlap(a, b)
                    better = pair[0] if a[0] >= b[0] else pair[1]
                    out.append(
                        f"m = {m}, {axis} {level:g}, {variant}: {better} reaches the higher S "
                        f"({max(a[0], b[0]):.1f} % against {min(a[0], b[0]):.1f} %); the "
                        f"intervals {'overlap' if overlap else 'do not overlap'}.")
    return out


def _grid_section(exp: Experiment, models: dict[str, list[dict[str, Any]]], media: Path,
                  rel_media: Path) -> list[str]:
    parts: list[str] = []
    counts = exp.evals[0].agents
    for axis, points in _grid_axes(exp).items():
        levels = [level for level, _ in points]
        cells = grid_cells(models, points, counts)
        changed = sorted({k for _, ev in points for k, _ in ev.overrides})
        parts += [f"### {axis.capitalize()}", "",
                  f"Evaluation: {points[0][1].caption.split(', observation')[0]}; the grid "
                  "sets " + (", ".join(f"`{k}`" for k in changed) or "nothing") + ".", ""]
        parts += [_grid_table(models, axis, points, counts), ""]
        name = f"{exp.name}-{axis.replace(' ', '-')}.png"
        if _grid_figure(cells, list(models), axis, levels, counts, media / name):
            parts += [f"![{exp.name}: S, F and D against {axis}]({(rel_media / name).as_posix()})",
                      ""]
        findings = _grid_findings(cells, list(models), axis, levels, counts)
        if findings:
            parts += ["Findings:", ""] + [f"- {f}" for f in findings] + [""]
    return parts


# ------------------------------------------------------------------------------- the page

# ------------------------------------------------------------------------------- measures

#: The fairness measures side by side: (summary key, column, digits); Gini: lower is fairer.
MEASURE_STATS = (("fairness_median", "F = 1/CV", 2), ("fairness_jain_median", "Jain", 3),
                 ("fairness_gini_median", "Gini (lower fairer)", 3),
                 ("fairness_maxmin_median", "min/max", 3))


def _overlap(a: tuple[float, float, float], b: tuple[float, float, float]) -> bool:
    """Whether two cells' intervals (value, lo, hi) overlap (touching counts)."""
    return not (a[2] < b[1] or b[2] < a[1])


def _best_of(scored: list[tuple[tuple[float, float, float], str]], lower: bool = False
             ) -> tuple[tuple[tuple[float, float, float], str], list[str]]:
    """The best of (cell, name) pairs (the highest value, or the lowest with ``lower``) and
    the names whose intervals do not overlap its interval."""
    best = (min if lower else max)(scored, key=lambda c: c[0][0])
    return best, [name for cell, name in scored if not _overlap(cell, best[0])]


def _reward_of(label: str) -> str:
    """``"FA+FR, reward jain"`` -> ``"jain"``."""
    return label.split(", ", 1)[-1].removeprefix("reward ")


def _measures_section(exp: Experiment, models: dict[str, list[dict[str, Any]]], media: Path,
                      rel_media: Path) -> list[str]:
    (ev,) = exp.evals
    stats = [("success_mean", "S %", 100.0, 1)] + [(k, c, 1.0, d) for k, c, d in MEASURE_STATS]
    stats += [("distance_median", "D", 1.0, 2), ("time_median", "T", 1.0, 2)]
    table, cells = _stat_table(
        ["m", "reward", "seeds"],
        [([str(m), _reward_of(label), str(len(entries))], label, entries, ev.name, m)
         for m in ev.agents for label, entries in models.items()], stats)
    parts = [f"Evaluation: {ev.caption}. Every model is scored on every measure of the "
             "per-agent distances (F = 1/CV is the paper's; Jain = 1/(1 + CV²); Gini: mean "
             "absolute difference over twice the mean, 0 when all are equal; min/max: the "
             "shortest distance over the longest). The reward's own measure is the row's "
             "`reward`.", "", table, ""]
    findings = []
    for m in ev.agents:
        for _, column, _ in MEASURE_STATS:
            scored = [(cells[(label, m, column)], _reward_of(label))
                      for label in models if (label, m, column) in cells]
            if len(scored) < 2:
                continue
            best, apart = _best_of(scored, lower=column.startswith("Gini"))
            findings.append(
                f"m = {m}: the best {column.split(' ')[0]} ({best[0][0]:.3f}) comes from the "
                f"{best[1]} reward; " + (
                    "its interval overlaps every other reward's." if not apart else
                    "its interval does not overlap those of the " + ", ".join(apart)
                    + " reward" + ("s" if len(apart) > 1 else "") + "."))
        base = next((label for label in models if label.endswith("reward cv")), None)
        for label in models:
            if base is None or label == base or (label, m, "D") not in cells \
                    or (base, m, "D") not in cells:
                continue
            ratio = cells[(label, m, "D")][0] / cells[(base, m, "D")][0]
            s_of = cells.get((label, m, "S %"), (float("nan"),))[0]
            same = _overlap(cells[(label, m, "D")], cells[(base, m, "D")])
            findings.append(f"m = {m}, {_reward_of(label)}: D {ratio:.3f}× the cv "
                            f"reward's (intervals {'overlap' if same else 'apart'}), "
                            f"S {s_of:.1f} %.")
    if findings:
        parts += ["Findings:", ""] + [f"- {f}" for f in findings] + [""]
    return parts


# ------------------------------------------------------------------------------- hetero

#: Fairness of distance, time and energy side by side: (summary key, column, scale, digits).
HETERO_STATS = (("success_mean", "S %", 100.0, 1), ("fairness_median", "F distance", 1.0, 2),
                ("fairness_time_median", "F time", 1.0, 2),
                ("fairness_energy_median", "F energy", 1.0, 2),
                ("distance_median", "D", 1.0, 2), ("time_median", "T", 1.0, 2),
                ("energy_total_median", "energy", 1.0, 1))


def _hetero_section(exp: Experiment, models: dict[str, list[dict[str, Any]]], media: Path,
                    rel_media: Path) -> list[str]:
    (ev,) = exp.evals
    table, cells = _stat_table(
        ["m", "model", "seeds"],
        [([str(m), label, str(len(entries))], label, entries, ev.name, m)
         for m in ev.agents for label, entries in models.items()], HETERO_STATS)
    parts = [f"Evaluation: {ev.caption}; the groups keep their proportions at every m "
             "([scenarios.md](scenarios.md)). F of each quantity is mean / (std + 1e-4) over "
             "the agents: of the distance each travelled (the paper's F), of the time each "
             "took to finish (the episode length for an agent that did not) and of the energy "
             "each spent (Σ |force|·dt); energy is the team's total.", "", table, ""]
    findings = []
    for m in ev.agents:
        for column in ("F distance", "F time", "F energy"):
            scored = [(cells[(label, m, column)], label) for label in models
                      if (label, m, column) in cells]
            if len(scored) >= 2:
                best, apart = _best_of(scored)
                findings.append(
                    f"m = {m}: the highest {column} ({best[0][0]:.2f}) is {best[1]}'s; "
                    + ("its interval overlaps every other model's." if not apart else
                       "its interval does not overlap " + ", ".join(f"{a}'s" for a in apart)
                       + "."))
        oa = "OA" if "OA" in models else None
        for label in models:
            if oa is None or label == oa:
                continue
            ratios = [f"{column} {cells[(label, m, column)][0] / cells[(oa, m, column)][0]:.2f}×"
                      for column in ("F distance", "F time", "F energy")
                      if (label, m, column) in cells and (oa, m, column) in cells]
            if ratios:
                findings.append(f"m = {m}, {label} against OA: " + ", ".join(ratios) + ".")
    if findings:
        parts += ["Findings:", ""] + [f"- {f}" for f in findings] + [""]
    return parts


# ------------------------------------------------------------------------------- leader

#: The tracking section's statistics: (summary key, column, scale, digits).
TRACKING_STATS = (("success_mean", "S %", 100.0, 1), ("fairness_median", "F", 1.0, 2),
                  ("distance_median", "D", 1.0, 2), ("tracking_mean", "tracking error", 1.0, 3),
                  ("tracking_final_mean", "final tracking error", 1.0, 3))


def _tracking_section(exp: Experiment, models: dict[str, list[dict[str, Any]]], media: Path,
                      rel_media: Path) -> list[str]:
    parts = ["Targets move, so nobody finishes: S is the share of agents on a slot at the "
             "episode's end under a min-sum assignment, the tracking error the mean over "
             "steps (the reset included) of the agents' mean distance to their min-sum "
             "assigned slot, the final one its last step's value; with a leader, the leader "
             "is left out of every statistic ([formations.md](formations.md)). Models trained "
             "on the static circle, observing the assigned slot.", ""]
    table, _ = _stat_table(
        ["scenario", "m", "model", "seeds"],
        [([ev.scenario or exp.scenario, str(m), label.split(", ")[0], str(len(entries))],
          label, entries, ev.name, m)
         for ev in exp.evals for m in ev.agents for label, entries in models.items()],
        TRACKING_STATS)
    parts += [table, ""]
    name = f"{exp.name}-tracking.png"
    if _tracking_figure(exp, models, media / name):
        parts += [f"![{exp.name}: tracking error over time]({(rel_media / name).as_posix()})",
                  ""]
    return parts


def tracking_series(entries: list[dict[str, Any]], eval_name: str, m: int) -> list[float]:
    """The per-step tracking error averaged over seeds (each seed's mean over episodes)."""
    series = [r["tracking_error_series"] for e in entries
              if (r := e["evals"].get(eval_name, {}).get("by_m", {}).get(m))
              and r.get("tracking_error_series")]
    if not series or len({len(s) for s in series}) != 1:
        return []
    return [sum(col) / len(col) for col in zip(*series, strict=True)]


def _tracking_figure(exp: Experiment, models: dict[str, list[dict[str, Any]]],
                     path: Path) -> bool:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    panels = [(ev, m) for ev in exp.evals for m in ev.agents]
    fig = Figure(figsize=(3.6 * len(panels), 3.0), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(panels), squeeze=False)[0]
    drew = False
    for ax, (ev, m) in zip(axes, panels, strict=True):
        for label, entries in models.items():
            series = tracking_series(entries, ev.name, m)
            if series:
                ax.plot(range(len(series)), series, label=label.split(", ")[0])
                drew = True
        ax.set(xlabel="step", ylabel="tracking error", title=f"{ev.name}, m = {m}")
        ax.grid(alpha=0.3)
    if not drew:
        return False
    axes[0].legend(fontsize=7)
    fig.savefig(path, dpi=90)
    return True


# ------------------------------------------------------------------------------- scale

#: The goals of the scale experiment: (m, S of FA+FR at least, F(FA+FR) / F(OA) at least).
SCALE_GOALS = ((100, 95.0, 1.15), (200, 90.0, 1.15))


def _scale_section(exp: Experiment, models: dict[str, list[dict[str, Any]]], media: Path,
                   rel_media: Path) -> list[str]:
    stats = [(k, c, sc, d) for k, c, sc, d in GRID_STATS]
    # Untimed evaluations before the first timed one (the small-team check, m = 3 and 10)
    # come first, then the timed scale table, then the untimed ones after it (longer
    # episodes).
    scaled = [ev for ev in exp.evals if ev.timed]
    first_timed = next((i for i, ev in enumerate(exp.evals) if ev.timed), len(exp.evals))
    before = list(exp.evals[:first_timed])
    after = [ev for ev in exp.evals[first_timed:] if not ev.timed]
    other_cells: dict[str, dict] = {}

    def untimed(ev: EvalSpec) -> list[str]:
        table, got = _stat_table(
            ["m", "model", "seeds"],
            [([str(m), label, str(len(entries))], label, entries, ev.name, m)
             for m in ev.agents for label, entries in models.items()], stats)
        other_cells[ev.name] = got
        return [f"With {' and '.join(map(str, ev.agents))} agents ({ev.caption}):", "",
                table, ""]

    parts: list[str] = []
    for ev in before:
        parts += untimed(ev)
    header = ["m", "episodes", "model", "seeds"] + [c for _, c, _, _ in stats] + [
        "ms per env step", "µs per agent-step"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    cells: dict[tuple[str, int, str], tuple[float, float, float]] = {}
    counts: list[int] = []
    per_agent: dict[int, list[float]] = {}  # µs per agent-step of each model
    for ev in scaled:
        for m in ev.agents:
            counts.append(m)
            for label, entries in models.items():
                row = [str(m), str(ev.episodes), label, str(len(entries))]
                for key, column, scale, digits in stats:
                    text, got = _cell(entries, ev.name, m, key, scale, digits)
                    row.append(text)
                    if got is not None:
                        cells[(label, m, column)] = got
                timing = [r["timing"] for e in entries
                          if (r := e["evals"].get(ev.name, {}).get("by_m", {}).get(m))
                          and "timing" in r]
                if timing:
                    ms = 1e3 * sum(t["wall_time_s"] for t in timing) / sum(
                        t["env_steps"] for t in timing)
                    row += [f"{ms:.2f}", f"{1e3 * ms / m:.1f}"]
                    per_agent.setdefault(m, []).append(1e3 * ms / m)
                else:
                    row += ["–", "–"]
                lines.append("| " + " | ".join(row) + " |")
    if not scaled:
        return parts
    first, last = scaled[0], scaled[-1]
    tail: list[str] = []
    for ev in after:
        tail += untimed(ev)
        # What more time gives: S at this episode length against the timed table's.
        by_m = []
        for m in ev.agents:
            pairs = [f"{label} {cells[(label, m, 'S %')][0]:.1f} → {got[0]:.1f} %"
                     for label in models if label.startswith("FA+FR")
                     and (got := other_cells[ev.name].get((label, m, "S %")))
                     and (label, m, "S %") in cells]
            if pairs:
                by_m.append(f"m = {m}: " + ", ".join(pairs))
        if by_m and ev.episode_length and first.episode_length:
            tail += [f"S with {first.episode_length}-step episodes → with "
                     f"{ev.episode_length}: " + "; ".join(by_m) + ".", ""]
    summary = node_cap_summary(
        [r.get("protocol", {}) for entries in models.values() for e in entries
         for ev in scaled for r in e["evals"].get(ev.name, {}).get("by_m", {}).values()])
    capped = ""
    if summary:
        caps, cut = summary
        capped = (f" Each graph holds at most {'/'.join(map(str, caps))} nodes "
                  "(`observation.max_nodes`, so that the padded arrays do not grow with every "
                  "entity); " + ("no graph of any of these evaluations had more entities in "
                                 "range, so the cap changed no result." if cut == 0 else
                                 f"{cut:,} graphs had more entities in range and lost their "
                                 "farthest."))
    parts += [f"Evaluation: {first.caption}; {last.episodes} episodes per seed at "
              f"m = {last.agents[0]}.{capped} Time per env step: wall time of the whole "
              f"evaluation ({first.batch_envs} episodes batched at once, {last.batch_envs} at "
              f"m = {last.agents[0]}; the policy's inference included; one torch thread) over "
              "its env steps, summed over seeds. It was measured while other jobs shared the "
              "machine, so read it as a scale, not a benchmark (`pymunk-fair bench` measures "
              "the env alone; `python benchmarks/scale_step.py` times a step with and without "
              "the cap in one run).", "", "\n".join(lines), ""]
    if len(per_agent) >= 2:
        lo, hi = min(per_agent), max(per_agent)
        a, b = (sum(per_agent[k]) / len(per_agent[k]) for k in (lo, hi))
        grows = b > a
        parts += [f"The cost per agent-step {'grows' if grows else 'does not grow'} with the "
                  f"team: {a:.0f} µs at m = {lo}, {b:.0f} µs at m = {hi} ({b / a:.1f}× for "
                  f"{hi / lo:g}× the agents)" + (
                      ", so a step costs more than in proportion to m: each agent's graph is "
                      "chosen from its distances to every other entity." if grows else "."),
                  ""]
    parts += tail
    # Goals, for each pair of OA and FA+FR models trained alike.
    # An experiment without OA runs of its own compares its FA+FR runs with the OA model it
    # names (exp.goal_reference).
    pairs = []
    own_fafr = f"FA+FR, {exp.runs_label}" if exp.runs_label else "FA+FR"
    for label in models:
        if label.startswith("FA+FR"):
            oa = "OA" + label[len("FA+FR"):]
            if oa in models:
                pairs.append((oa, label))
            elif label == own_fafr and exp.goal_reference in models:
                pairs.append((exp.goal_reference, label))
    goal_lines = ["| goal | m | models | ours | met |", "|---|---|---|---|---|"]
    for oa, fafr in pairs:
        kind = fafr.split(", ", 1)[1] if ", " in fafr else ""
        if oa != "OA" + fafr[len("FA+FR"):]:
            kind += f" (F against {oa})"
        for m, s_goal, f_goal in SCALE_GOALS:
            s_got = cells.get((fafr, m, "S %"))
            f_a, f_b = cells.get((fafr, m, "F")), cells.get((oa, m, "F"))
            if s_got:
                goal_lines.append(f"| S(FA+FR) ≥ {s_goal:g} % | {m} | {kind} | "
                                  f"{s_got[0]:.1f} % | {'yes' if s_got[0] >= s_goal else 'no'} |")
            if f_a and f_b:
                ratio = f_a[0] / f_b[0]
                goal_lines.append(f"| F(FA+FR) ≥ {f_goal:g}·F(OA) | {m} | {kind} | "
                                  f"{ratio:.3f}× | {'yes' if ratio >= f_goal else 'no'} |")
    if len(goal_lines) > 2:
        parts += ["Goals:", "", "\n".join(goal_lines), ""]
    if exp.tunes is not None:
        parts += _tuning_change(exp, models, [cells] + [other_cells[ev.name] for ev in before])
    shown = [label for label in models if label.startswith(("OA", "FA+FR"))]
    name = f"{exp.name}-curves.png"
    if shown and _scale_figure(cells, shown, sorted(set(counts)), media / name):
        parts += [f"![{exp.name}: S and F against m]({(rel_media / name).as_posix()})", ""]
    video = media / "scale-fafr-100.mp4"
    if video.is_file() and exp.name == "scale":
        parts += [f"A video of the seed-0 FA+FR model with 100 agents: "
                  f"[{(rel_media / video.name).as_posix()}]({(rel_media / video.name).as_posix()})"
                  " (`pymunk-fair render nav3 --checkpoint models/nav3-fafr.pt --agents 100 "
                  "--set world.size=9.487 --set episode.length=50 --seed 100000 --out "
                  "docs/media/scale-fafr-100.mp4`).", ""]
    return parts


def _tuning_change(exp: Experiment, models: dict[str, list[dict[str, Any]]],
                   tables: list[dict[tuple[str, int, str], tuple[float, float, float]]]
                   ) -> list[str]:
    """What fine-tuning changed, model by model: S and F of the runs started from the reused
    runs against those reused runs, at every m of the 50-step tables."""
    lines = []
    for variant in ("OA", "FA+FR"):
        base, tuned = f"{variant}, {exp.reuse_label}", f"{variant}, {exp.runs_label}"
        if base not in models or tuned not in models:
            continue
        found: dict[int, list[str]] = {}
        for table in tables:
            for (label, m, column), got in table.items():
                if label == tuned and column in ("S %", "F") and (base, m, column) in table:
                    was = table[(base, m, column)][0]
                    digits = 1 if column == "S %" else 2
                    found.setdefault(m, []).append(
                        f"{column.split()[0]} {was:.{digits}f} → {got[0]:.{digits}f}")
        if found:
            lines.append(f"- {variant}: " + "; ".join(
                f"m = {m}: {', '.join(found[m])}" for m in sorted(found)) + ".")
    if not lines:
        return []
    return [f"What the runs {exp.runs_label} change against the runs they start from, "
            f"{exp.reuse_label} (means over seeds from the 50-step tables above; S in %):", "",
            *lines, ""]


def _scale_figure(cells: dict[tuple[str, int, str], tuple[float, float, float]],
                  models: list[str], counts: list[int], path: Path) -> bool:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12.0, 3.2), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 3)
    drew = False
    for ax, column in zip(axes, ("S %", "F", "D"), strict=True):
        for label in models:
            pts = [(m, cells[(label, m, column)]) for m in counts if (label, m, column) in cells]
            if pts:
                ax.errorbar([m for m, _ in pts], [c[0] for _, c in pts],
                            yerr=[[c[0] - c[1] for _, c in pts], [c[2] - c[0] for _, c in pts]],
                            marker="o", capsize=3, label=label)
                drew = True
        ax.set(xscale="log", xlabel="agents m", ylabel=column, title=column)
        # Ticks at the counts played, in plain numbers (log-axis minor labels overlap).
        ax.set_xticks(counts, [str(m) for m in counts])
        ax.minorticks_off()
        ax.grid(alpha=0.3)
    if not drew:
        return False
    axes[0].legend(fontsize=7)
    fig.savefig(path, dpi=90)
    return True


# ------------------------------------------------------------------------------- frontier


#: Rewards whose S falls below this (percent) are not trade-offs but failures: left out of the
#: frontier and named as collapsed.
FRONTIER_MIN_S = 50.0


def _collapse(name: str, seed_s: list[float], s: float, f: float, d: float) -> str:
    """A frontier point that collapses: on which seeds, S per seed, its F and D."""
    low = sum(v < FRONTIER_MIN_S for v in seed_s)
    which = "" if low == len(seed_s) else f" on {low} of {len(seed_s)} seeds"
    return (f"{name} collapses{which} (S {s:.1f} %, per seed "
            f"{', '.join(f'{v:.1f}' for v in seed_s)} %; F {f:.2f}, D {d:.2f})")


def _frontier_section(exp: Experiment, models: dict[str, list[dict[str, Any]]], media: Path,
                      rel_media: Path) -> list[str]:
    from .experiments import frontier_points

    (ev,) = exp.evals
    # Model label -> name in the tables: the (lambda, tau0) points, then OA and RA.
    names: dict[str, str] = {}
    for lam, shift, part, variant in frontier_points():
        label = f"{variant}, {EXPERIMENTS[part].runs_label or exp.reuse_label}"
        names[label] = ("λ 0 (FA)" if lam == 0 else
                        f"λ {lam:g}, τ0 {shift:g}" + (" (paper)" if part == "nav" else ""))
    for variant in ("OA", "RA"):
        names[f"{variant}, {exp.reuse_label}"] = variant
    shown = [label for label in names if label in models]
    table, cells = _stat_table(
        ["m", "reward", "seeds"],
        [([str(m), names[label], str(len(models[label]))], label, models[label], ev.name, m)
         for m in ev.agents for label in shown], GRID_STATS)
    missing = [n for label, n in names.items() if label not in models]
    parts = [f"Evaluation: {ev.caption}. Each row is FA+FR trained with R_fair = λ·tanh(F − τ0)"
             " at that (λ, τ0), the paper's reward constants otherwise; OA and RA are the nav "
             "runs.", "", table, ""]
    if missing:
        parts += ["Not trained yet: " + "; ".join(missing) + ".", ""]
    findings = []
    for m in ev.agents:
        pts = [(cells[(label, m, "F")][0], cells[(label, m, "D")][0], label) for label in shown
               if (label, m, "F") in cells and (label, m, "D") in cells
               and names[label] not in ("OA", "RA")]
        # A reward under which the team no longer covers the goals is no trade-off: its F
        # comes from every agent wandering as far as the others, not from sharing the work.
        # One training seed that collapses is enough: the reward is not safe to choose.
        seed_s = {p[2]: [100.0 * sum(v) / len(v)
                         for v in _episode_values(models[p[2]], ev.name, m, "success_rate")]
                  for p in pts}
        failed = [p for p in pts if any(v < FRONTIER_MIN_S for v in seed_s[p[2]])]
        if failed:
            findings.append(
                f"m = {m}: " + "; ".join(
                    _collapse(names[p[2]], seed_s[p[2]], cells[(p[2], m, "S %")][0], p[0], p[1])
                    for p in failed)
                + f": below S {FRONTIER_MIN_S:g} % the fairness term wins over covering the "
                "goals, and the agents wander so that their distances come out equal. These "
                "points are left out of the frontier.")
        pts = [p for p in pts if p not in failed]
        # Pareto-efficient: no other point is at least as fair and at least as short, and
        # strictly better in one.
        front = [p for p in pts if not any(q[0] >= p[0] and q[1] <= p[1] and q[:2] != p[:2]
                                           for q in pts)]
        if front:
            front.sort(key=lambda p: p[1])
            findings.append(f"m = {m}: on the frontier (no other reward is both fairer and "
                            "shorter): " + "; ".join(f"{names[p[2]]} (F {p[0]:.2f}, D "
                                                       f"{p[1]:.2f})" for p in front) + ".")
    if findings:
        parts += ["Findings:", ""] + [f"- {f}" for f in findings] + [""]
    name = f"{exp.name}-f-d.png"
    if _frontier_figure(cells, shown, names, ev.agents, media / name):
        parts += [f"![{exp.name}: F against D]({(rel_media / name).as_posix()})", ""]
    return parts


def _frontier_figure(cells: dict[tuple[str, int, str], tuple[float, float, float]],
                     shown: list[str], names: dict[str, str], counts: tuple[int, ...],
                     path: Path) -> bool:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(5.0 * len(counts), 4.0), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(counts), squeeze=False)[0]
    drew = False
    for ax, m in zip(axes, counts, strict=True):
        for label in shown:
            f, d = cells.get((label, m, "F")), cells.get((label, m, "D"))
            if f is None or d is None:
                continue
            marker = {"OA": "s", "RA": "^"}.get(names[label], "o")
            ax.errorbar(d[0], f[0], xerr=[[d[0] - d[1]], [d[2] - d[0]]],
                        yerr=[[f[0] - f[1]], [f[2] - f[0]]], marker=marker, capsize=2,
                        color="black" if marker != "o" else None)
            ax.annotate(names[label], (d[0], f[0]), fontsize=6, xytext=(3, 3),
                        textcoords="offset points")
            drew = True
        ax.set(xlabel="D (lower better)", ylabel="F (higher better)", title=f"m = {m}")
        ax.grid(alpha=0.3)
    if not drew:
        return False
    fig.savefig(path, dpi=90)
    return True


def _scale_unfinished(out: Path, name: str = "scale") -> list[str]:
    """Where large teams lose S: the unfinished agents of the seed-0 models of experiment
    ``name`` (``NAME-unfinished.json``, written by ``python -m agents.paper.scale_unfinished``)."""
    path = Path(out) / f"{name}-unfinished.json"
    if not path.is_file():
        return []
    from ..api import row_labels
    from .scale_unfinished import format_unfinished

    data = json.loads(path.read_text())
    rows = data["rows"]
    if not rows:
        return []
    models = list(dict.fromkeys(r["model"] for r in rows))
    labels = list(dict.fromkeys(r["label"] for r in rows))
    counts = list(dict.fromkeys(r["agents"] for r in rows))
    named = "" if labels == row_labels(models, None) else f" --label '{','.join(labels)}'"
    command = (f"python -m agents.paper.scale_unfinished {' '.join(models)} --agents "
               f"{','.join(map(str, counts))} --episodes {rows[0]['episodes']}{named} --out "
               f"{path.as_posix()}")
    parts = ["**Where the success is lost.** The seed-0 models played episodes 0 to "
             f"{rows[0]['episodes'] - 1} of the 50-step protocol above: the share of agents "
             "not yet finished after every 10 steps, and, for the agents still unfinished at "
             "the end, the distance to the nearest goal no agent holds (the goal slot 1 of "
             "their ego vector shows), whether another unfinished agent is nearer to that goal "
             "(contested: only one of them can take it), and whether it lies beyond the "
             f"sensing radius ({rows[0]['sensing_radius']:.1f}): `{command}`.", "",
             format_unfinished(data), ""]
    big = [r for r in rows if r["unfinished_at_end"]]
    if big:
        contested = [100 * r["contested"] / r["unfinished_at_end"] for r in big]
        first = [100 * r["unfinished_share"][0] for r in big]
        last = [100 * r["unfinished_share"][-1] for r in big]
        def span(values: list[float]) -> str:
            lo, hi = f"{min(values):.0f}", f"{max(values):.0f}"
            return lo if lo == hi else f"{lo}–{hi}"

        parts += [f"From {span(first)} % unfinished after "
                  f"{rows[0]['steps'][0]} steps the share falls to {span(last)} % at the end. "
                  f"Of the agents unfinished at the end, "
                  f"{span(contested)} % head for a free goal that "
                  "another unfinished agent is nearer to: several agents chase the same last "
                  "goals, and each that loses must then travel to one farther away. "
                  + ("In training, with 3 agents and 3 goals, a goal has at most two other "
                     "claimants." if name == "scale" else
                     f"These models trained on with {SCALE_TUNING_AGENTS} agents and goals, "
                     f"where a goal has up to {SCALE_TUNING_AGENTS - 1} other claimants."), ""]
    return parts


def _part_owner(part: str) -> str | None:
    """The first beyond-page experiment (in ``all`` order) that reuses the part ``part``."""
    return next((name for name, exp in EXPERIMENTS.items()
                 if exp.page == "beyond" and part in dict(exp.reuses)), None)


#: Sections by how an experiment is shown; experiments with grids use :func:`_grid_section`.
SECTIONS: dict[str, Callable[[Experiment, dict[str, list[dict[str, Any]]], Path, Path],
                             list[str]]] = {"measures": _measures_section, "scale": _scale_section,
                                              "scale-tuned": _scale_section,
                                              "scale-frontier": _scale_section,
                              "frontier": _frontier_section,
                              "leader": _tracking_section,
                              "hetero": _hetero_section}


def write_beyond_page(out: Path, page: Path, media: Path | None = None) -> Path:
    """Generate the beyond-the-paper page from the sweep in ``out`` to ``page`` (figures in
    ``media``, default ``media/`` beside the page); returns ``page``."""
    out, page = Path(out), Path(page)
    media = Path(media) if media is not None else page.parent / "media"
    media.mkdir(parents=True, exist_ok=True)
    rel_media = Path("media") if media.parent == page.parent else media
    sweep = load_sweep(out)
    parts = [
        "# Beyond the paper",
        "",
        f"This page is generated by `pymunk-fair reproduce --report --out "
        f"{out.as_posix()}` from the JSON files of the run folders under `{out.as_posix()}/`"
        " (beside the paper's results page); do not edit it by hand.",
        "",
        "The experiments the paper names as future work, each run by `pymunk-fair reproduce "
        "NAME` (resumable, three training seeds by default). How to read a cell: each "
        "training seed's model plays the same 100 evaluation episodes (episode k seeded "
        "`100000 + 1000 k`, never used for a training choice); per seed we take the median "
        "F, the mean S, the median T and the median D over its episodes (the paper's "
        "statistics); the cell is their mean over seeds with, in brackets, a 95 % bootstrap "
        "interval over seeds × episodes (as on the results page). Unless a section says "
        "otherwise evaluations use the paper's navigation protocol: a 3 × 3 arena and "
        "50-step episodes.",
        "",
    ]
    missing = []
    for name, exp in EXPERIMENTS.items():
        if exp.page != "beyond":
            continue  # the paper's page shows it, or (a part) the experiment reusing it
        names = {ev.name for ev in exp.evals}
        # Models evaluated for this experiment (reused runs exist before their evaluations).
        models = {label: entries for label, entries in model_runs(sweep, exp).items()
                  if any(names & set(e["evals"]) for e in entries)}
        if not models:
            missing.append(name)
            continue
        parts += [f"## `{name}`: {exp.description}", ""]
        own = _runs_of(sweep, exp)
        for reused, kept in exp.reuses:  # parts trained for this experiment
            # A part reused by several experiments counts towards the first one's compute.
            if EXPERIMENTS[reused].page == "part" and _part_owner(reused) == name:
                for variant, entries in _runs_of(sweep, EXPERIMENTS[reused]).items():
                    if variant in kept:
                        own.setdefault(f"{reused}/{variant}", entries)
        compute = _compute_line(own)
        if compute:
            parts += [compute, ""]
        settings = _settings_line(exp, own)
        if settings:
            parts += [settings, ""]
        absent = [v for v in exp.variants if not own.get(v)]
        if absent:
            parts += ["No finished runs of its own yet for: " + ", ".join(absent) + ".", ""]
        section = SECTIONS.get(name, _grid_section)
        parts += section(exp, models, media, rel_media)
        if name in ("scale", "scale-tuned"):
            parts += _scale_unfinished(out, name)
    if missing:
        parts += ["## Not run yet", "",
                  "No finished runs in this sweep for: " + ", ".join(f"`{n}`" for n in missing)
                  + f" (`pymunk-fair reproduce {' '.join(missing)} --out {out.as_posix()}`).",
                  ""]
    page.parent.mkdir(parents=True, exist_ok=True)
    page.write_text("\n".join(parts).rstrip() + "\n")
    return page
