"""The paper's published numbers, as data, for the results page to set ours beside.

Every table of *Cooperation and Fairness in Multi-Agent Reinforcement Learning* (Aloor et al.)
is keyed here by what its rows are: (agent count m, model) or (shape, model), with values
(median F, mean S %, median T, median D) over 100 evaluation episodes of models trained with 3
agents. The paper gives no seeds or intervals: these are single numbers.
"""

from __future__ import annotations

__all__ = ["PAPER_HEADLINES", "PAPER_TABLES", "Row"]

Row = tuple[float, float, float, float]
"""(F, S %, T, D): median fairness, mean success in percent, median time fraction, median
total distance."""

PAPER_TABLES: dict[str, dict[tuple, Row]] = {
    # Table "result_nav_table": goal coverage, no walls.
    "nav": {
        (3, "RA"): (1.84, 87.7, 0.68, 4.42),
        (3, "OA"): (1.86, 100.0, 0.40, 4.08),
        (3, "FA"): (2.11, 100.0, 0.40, 4.06),
        (3, "FA+FR"): (2.09, 99.7, 0.39, 4.04),
        (5, "RA"): (1.50, 86.0, 0.85, 6.67),
        (5, "OA"): (1.36, 99.6, 0.47, 5.47),
        (5, "FA"): (1.58, 99.8, 0.46, 5.81),
        (5, "FA+FR"): (1.71, 99.8, 0.43, 5.60),
        (7, "RA"): (1.38, 82.6, 0.94, 9.42),
        (7, "OA"): (1.16, 98.3, 0.59, 7.40),
        (7, "FA"): (1.35, 98.3, 0.56, 7.64),
        (7, "FA+FR"): (1.40, 99.1, 0.53, 8.12),
        (10, "RA"): (1.32, 79.3, 0.99, 13.79),
        (10, "OA"): (1.05, 94.0, 0.77, 10.04),
        (10, "FA"): (1.30, 96.6, 0.73, 10.58),
        (10, "FA+FR"): (1.30, 95.6, 0.76, 11.68),
    },
    # Table "result_FEN_comparison" (its FA+FR rows equal the navigation table's).
    "fen": {
        (3, "FEN"): (1.01, 10.0, 1.0, 1.52),
        (5, "FEN"): (1.08, 10.0, 1.0, 3.70),
        (7, "FEN"): (1.05, 10.0, 1.0, 4.77),
        (10, "FEN"): (1.07, 10.0, 1.0, 7.30),
    },
    # Table "result_circle_table": circle formation.
    "formation": {
        (3, "OA"): (1.39, 100.0, 0.28, 1.99),
        (3, "FA"): (1.43, 99.7, 0.25, 1.87),
        (3, "FA+FR"): (1.50, 100.0, 0.22, 1.67),
        (5, "OA"): (1.29, 100.0, 0.31, 3.03),
        (5, "FA"): (1.29, 96.8, 0.32, 2.99),
        (5, "FA+FR"): (1.40, 99.8, 0.30, 3.10),
        (7, "OA"): (1.18, 98.8, 0.33, 3.91),
        (7, "FA"): (1.20, 93.0, 0.48, 4.90),
        (7, "FA+FR"): (1.25, 99.6, 0.36, 4.10),
        (10, "OA"): (1.18, 96.8, 0.37, 5.32),
        (10, "FA"): (1.03, 82.8, 0.73, 10.64),
        (10, "FA+FR"): (1.16, 98.9, 0.43, 6.37),
    },
    # Table "result_all_formation": circle-trained models on every shape with 5 agents.
    "formation-shapes": {
        ("circle", "OA"): (1.29, 100.0, 0.31, 3.03),
        ("circle", "FA"): (1.29, 96.8, 0.32, 2.99),
        ("circle", "FA+FR"): (1.40, 99.8, 0.30, 3.10),
        ("line", "OA"): (1.34, 97.8, 0.54, 6.12),
        ("line", "FA"): (1.70, 100.0, 0.73, 13.16),
        ("line", "FA+FR"): (1.42, 96.2, 0.73, 8.06),
        ("arrow", "OA"): (1.29, 100.0, 0.49, 4.96),
        ("arrow", "FA"): (1.36, 86.0, 0.92, 10.24),
        ("arrow", "FA+FR"): (1.36, 96.0, 0.58, 6.08),
        ("infinity", "OA"): (1.12, 99.4, 0.61, 6.16),
        ("infinity", "FA"): (1.31, 94.4, 0.68, 7.26),
        ("infinity", "FA+FR"): (1.22, 99.6, 0.57, 6.02),
    },
    # Table "tab:fairness_example": one episode of each navigation model.
    "example": {
        ("episode", "RA"): (6.50, 66.7, 1.00, 10.81),
        ("episode", "OA"): (3.45, 100.0, 0.68, 9.36),
        ("episode", "FA"): (4.81, 100.0, 0.64, 9.96),
        ("episode", "FA+FR"): (6.14, 100.0, 0.62, 9.82),
    },
}

#: The paper's headline comparisons, as it states them (mean ± spread over agent counts).
PAPER_HEADLINES: dict[str, str] = {
    "fafr_vs_oa": "FA+FR vs OA: fairness +20.65 ± 5 %, distance +6.86 ± 6 %",
    "fafr_vs_ra": "FA+FR vs RA: distance -13.85 ± 3 %, fairness +5.04 ± 7 %",
    "circle_fafr_vs_oa": "circle, FA+FR vs OA: fairness +5.55 ± 3 %, distance +2.96 ± 12 %",
}
