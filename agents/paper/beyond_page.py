"""The page of the experiments beyond the paper (``docs/beyond.md``), generated from a sweep.

``pymunk-fair reproduce --report`` writes it beside the paper's results page. Every number is
computed from the run folders' JSON files, as on the results page: a cell is the mean over
training seeds of each seed's statistic (median F, mean S, median T, median D over 100
episodes) with a 95 % bootstrap interval over seeds x episodes
(:func:`agents.paper.results_page.bootstrap_interval`). Each experiment's section has its
tables, its figures and a list of findings, each finding a comparison read off the tables.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from .experiments import EXPERIMENTS, EvalSpec, Experiment
from .results_page import _compute_line, _runs_of, _settings_line, cell_interval, load_sweep

__all__ = ["GRID_STATS", "model_runs", "write_beyond_page"]

#: The statistics of a grid's tables and figures: (summary key, column, scale, digits).
GRID_STATS = (("success_mean", "S %", 100.0, 1), ("fairness_median", "F", 1.0, 2),
              ("distance_median", "D", 1.0, 2), ("time_median", "T", 1.0, 2))

#: Label of the runs an experiment reuses from another one (the nav models trained clean).
REUSED_LABEL = "trained clean"


def model_runs(sweep: dict[str, Any], exp: Experiment) -> dict[str, list[dict[str, Any]]]:
    """Finished runs by model label: ``"OA, trained clean"`` for the runs the experiment
    reuses, ``"OA, <exp.runs_label>"`` for its own (``"OA"`` when it has no label)."""
    out: dict[str, list[dict[str, Any]]] = {}
    for name, kept in exp.reuses:
        by_variant = _runs_of(sweep, EXPERIMENTS[name])
        for variant in kept:
            if by_variant.get(variant):
                out[f"{variant}, {REUSED_LABEL}"] = by_variant[variant]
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


# ------------------------------------------------------------------------------- grids


def _grid_axes(exp: Experiment) -> dict[str, list[EvalSpec]]:
    """The experiment's evaluation grids: axis name -> its evaluations in level order."""
    axes: dict[str, list[EvalSpec]] = {}
    for ev in exp.evals:
        if ev.axis is not None and ev.level is not None:
            axes.setdefault(ev.axis, []).append(ev)
    for evs in axes.values():
        evs.sort(key=lambda e: float(e.level))  # type: ignore[arg-type]
    return axes


def grid_cells(models: dict[str, list[dict[str, Any]]], evals: list[EvalSpec],
               counts: tuple[int, ...]) -> dict[tuple[str, int, str, float], tuple]:
    """Every cell of a grid: (model, m, stat column, level) -> (value, lo, hi)."""
    cells: dict[tuple[str, int, str, float], tuple] = {}
    for label, entries in models.items():
        for m in counts:
            for ev in evals:
                for key, column, scale, _ in GRID_STATS:
                    got = cell_interval(entries, ev.name, m, key, scale)
                    if got is not None:
                        cells[(label, m, column, float(ev.level))] = got  # type: ignore[arg-type]
    return cells


def _grid_table(models: dict[str, list[dict[str, Any]]], axis: str, evals: list[EvalSpec],
                counts: tuple[int, ...]) -> str:
    header = ["m", axis, "model", "seeds"] + [c for _, c, _, _ in GRID_STATS]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for m in counts:
        for ev in evals:
            for label, entries in models.items():
                row = [str(m), f"{ev.level:g}", label, str(len(entries))]
                row += [_cell(entries, ev.name, m, key, scale, digits)[0]
                        for key, _, scale, digits in GRID_STATS]
                lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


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
    variants = sorted({label.split(",")[0] for label in models})
    for m in counts:
        for variant in variants:
            pair = [label for label in models if label.split(",")[0] == variant]
            if len(pair) != 2:
                continue
            a, b = (cells.get((label, m, "S %", high)) for label in pair)
            if a and b:
                overlap = not (a[2] < b[1] or b[2] < a[1])
                better = pair[0] if a[0] >= b[0] else pair[1]
                out.append(
                    f"m = {m}, {axis} {high:g}, {variant}: {better} reaches the higher S "
                    f"({max(a[0], b[0]):.1f} % against {min(a[0], b[0]):.1f} %); the "
                    f"intervals {'overlap' if overlap else 'do not overlap'}.")
    return out


def _grid_section(exp: Experiment, models: dict[str, list[dict[str, Any]]], media: Path,
                  rel_media: Path) -> list[str]:
    parts: list[str] = []
    counts = exp.evals[0].agents
    for axis, evals in _grid_axes(exp).items():
        levels = [float(e.level) for e in evals]  # type: ignore[arg-type]
        cells = grid_cells(models, evals, counts)
        parts += [f"### {axis.capitalize()} ({evals[0].caption.split(', observation')[0]})",
                  ""]
        parts += [_grid_table(models, axis, evals, counts), ""]
        name = f"{exp.name}-{axis.replace(' ', '-')}.png"
        if _grid_figure(cells, list(models), axis, levels, counts, media / name):
            parts += [f"![{exp.name}: S, F and D against {axis}]({(rel_media / name).as_posix()})",
                      ""]
        findings = _grid_findings(cells, list(models), axis, levels, counts)
        if findings:
            parts += ["Findings:", ""] + [f"- {f}" for f in findings] + [""]
    return parts


# ------------------------------------------------------------------------------- the page

#: Sections by how an experiment is shown; experiments with grids use :func:`_grid_section`.
SECTIONS: dict[str, Callable[[Experiment, dict[str, list[dict[str, Any]]], Path, Path],
                             list[str]]] = {}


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
            continue
        models = model_runs(sweep, exp)
        if not models:
            missing.append(name)
            continue
        parts += [f"## `{name}`: {exp.description}", ""]
        own = _runs_of(sweep, exp)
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
    if missing:
        parts += ["## Not run yet", "",
                  "No finished runs in this sweep for: " + ", ".join(f"`{n}`" for n in missing)
                  + f" (`pymunk-fair reproduce {' '.join(missing)} --out {out.as_posix()}`).",
                  ""]
    page.parent.mkdir(parents=True, exist_ok=True)
    page.write_text("\n".join(parts).rstrip() + "\n")
    return page
