"""Results in the paper's format: a table of median F, mean S%, median T, median D (with
10th/90th percentiles) per model and agent count, and violin plots of F and D."""

from __future__ import annotations

from pathlib import Path
from typing import Any

__all__ = ["eval_tables", "labelled_rows", "node_cap_summary", "results_table", "violin_plot"]


def _cell(summary: dict[str, float], key: str, scale: float = 1.0, stat: str = "median") -> str:
    mid = summary[f"{key}_{stat}"] * scale
    lo, hi = summary[f"{key}_p10"] * scale, summary[f"{key}_p90"] * scale
    return f"{mid:.2f} [{lo:.2f}, {hi:.2f}]"


def node_cap_summary(protocols: list[dict[str, Any]]) -> tuple[list[int], int] | None:
    """The ``observation.max_nodes`` caps of evaluations with these protocols (sorted) and
    the graphs they cut in all; None when none had a cap."""
    capped = [p for p in protocols if "max_nodes" in p]
    if not capped:
        return None
    return sorted({p["max_nodes"] for p in capped}), sum(p["graphs_cut"] for p in capped)


def results_table(runs: list[dict[str, Any]], in_order: bool = False) -> str:
    """A Markdown table, one row per (agent count, model), with the protocol stated above it.

    Rows go by agent count, then by model name, or in the order of ``runs`` with ``in_order``.
    Rows that carry a ``variant`` (RA, OA, FA, FA+FR, FEN) show it in a column of its own."""
    if not runs:
        return "(no results)"
    protocols = {(r["protocol"]["world_size"], r["protocol"]["episode_length"],
                  r["protocol"]["episodes"]) for r in runs}
    lines = []
    named = {r["protocol"].get("name") for r in runs}
    paper = " the paper's protocol:" if named == {"paper"} else ""
    for size, length, episodes in sorted(protocols):
        lines.append(
            f"Protocol:{paper} {size:g} x {size:g} arena, {length}-step episodes, {episodes} "
            "episodes "
            "per row, no assignment (an agent finishes on any free goal), greedy actions. "
            "Median [10th, 90th percentile]; S is the mean."
        )
    capped = node_cap_summary([r["protocol"] for r in runs])
    if capped:
        caps, cut = capped
        lines.append(
            f"Graphs hold at most {'/'.join(map(str, caps))} nodes (observation.max_nodes): "
            + ("no graph had more entities in range, so the results are those without the cap."
               if cut == 0 else f"{cut:,} graphs had more entities in range and lost their "
               "farthest."))
    # Formations: S, T and D both ways (at finishing, and by shape test / at the first pass
    # of the shape test, as the reference code measures them).
    shape = all("pass_distance_median" in r["summary"] for r in runs)
    if shape:
        lines.append("Formation: S, T and D at finishing; S (shape) passes the shape test at the "
                     "end; T and D (first pass) stop at each agent's first pass of the shape "
                     "test.")
    lines.append("")
    with_variant = all("variant" in r for r in runs)
    head = "| m | model | variant |" if with_variant else "| m | model |"
    rule = "|---|---|---|" if with_variant else "|---|---|"
    if shape:
        lines.append(f"{head} F (higher better) | S % | S % (shape) | T (lower better) | "
                     "T (first pass) | D (lower better) | D (first pass) |")
        lines.append(f"{rule}---|---|---|---|---|---|---|")
    else:
        lines.append(f"{head} F (higher better) | S % | T (lower better) | D (lower better) |")
        lines.append(f"{rule}---|---|---|---|")
    order = (lambda r: r["protocol"]["agents"]) if in_order else \
        (lambda r: (r["protocol"]["agents"], r["model"]))
    for r in sorted(runs, key=order):
        s = r["summary"]
        name = f"{r['model']} | {r['variant']}" if with_variant else r["model"]
        if shape:
            lines.append(
                f"| {r['protocol']['agents']} | {name} | {_cell(s, 'fairness')} | "
                f"{100 * s['success_mean']:.1f} | {100 * s['shape_success_mean']:.1f} | "
                f"{_cell(s, 'time')} | {_cell(s, 'pass_time')} | {_cell(s, 'distance')} | "
                f"{_cell(s, 'pass_distance')} |"
            )
            continue
        lines.append(
            f"| {r['protocol']['agents']} | {name} | {_cell(s, 'fairness')} | "
            f"{100 * s['success_mean']:.1f} | {_cell(s, 'time')} | {_cell(s, 'distance')} |"
        )
    return "\n".join(lines)


def labelled_rows(runs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """eval's results as the table and plots show them: each row's ``label`` as its model,
    its reward variant (``model`` in the results) as ``variant``."""
    return [{**r, "model": r["label"], "variant": r["model"]} for r in runs]


def eval_tables(runs: list[dict[str, Any]]) -> str:
    """The paper-format tables ``pymunk-fair eval`` prints for its results (one per scenario,
    its protocol line naming it; rows in the order of ``runs``, labelled as
    :func:`labelled_rows` does)."""
    rows = labelled_rows(runs)
    names = list(dict.fromkeys(r["protocol"].get("scenario", "") for r in rows))
    tables = []
    for name in names:
        table = results_table([r for r in rows if r["protocol"].get("scenario", "") == name],
                              in_order=True)
        if name:
            named = f"Protocol: scenario {name}, "
            table = table.replace("Protocol: ", named)
            if named not in table:  # results_table worded otherwise: say it above the table
                table = f"Scenario: {name}\n{table}"
        tables.append(table)
    return "\n\n".join(tables)


def violin_plot(runs: list[dict[str, Any]], path: Path) -> Path:
    """Violin plots of F and D per agent count, one violin per model (as the paper's figures)."""
    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    counts = sorted({r["protocol"]["agents"] for r in runs})
    models = list(dict.fromkeys(r["model"] for r in runs))  # in the order given
    fig = Figure(figsize=(4 * len(counts), 6.5), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, len(counts), squeeze=False)
    for col, m in enumerate(counts):
        for row, (key, label) in enumerate((("fairness", "fairness F"),
                                            ("total_distance", "distance D"))):
            ax = axes[row][col]
            data, names = [], []
            for model in models:
                run = next((r for r in runs if r["model"] == model and r["protocol"]["agents"] == m),
                           None)
                if run is None:
                    continue
                data.append(np.array([e[key] for e in run["episodes"]], dtype=float))
                names.append(model)
            if data:
                ax.violinplot(data, showmedians=True, showmeans=True, quantiles=[[0.1, 0.9]] * len(data))
                ax.set_xticks(range(1, len(names) + 1), names)
            ax.set_title(f"{m} agents: {label}")
            ax.grid(alpha=0.3)
    fig.savefig(path, dpi=110)
    return Path(path)
