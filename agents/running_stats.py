"""Running statistics shared by the trainers and their remote workers (no torch needed)."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["RunningMeanStd"]


class RunningMeanStd:
    """Running mean and variance of value targets (Chan et al. parallel update)."""

    def __init__(self) -> None:
        self.mean, self.var, self.count = 0.0, 1.0, 1e-4

    def update(self, x: np.ndarray) -> None:
        if x.size == 0:
            return
        b_mean, b_var, b_count = float(x.mean()), float(x.var()), x.size
        delta = b_mean - self.mean
        total = self.count + b_count
        self.mean += delta * b_count / total
        m2 = self.var * self.count + b_var * b_count + delta**2 * self.count * b_count / total
        self.var, self.count = m2 / total, total

    @property
    def std(self) -> float:
        return math.sqrt(max(self.var, 1e-8))

    def state_dict(self) -> dict[str, float]:
        return {"mean": self.mean, "var": self.var, "count": self.count}

    def load_state_dict(self, state: dict[str, float]) -> None:
        values = [float(state[k]) for k in ("mean", "var", "count")]
        if not all(math.isfinite(v) for v in values) or values[1] < 0 or values[2] < 0:
            raise ValueError(f"mean, var and count must be finite, var and count >= 0: {values}")
        self.mean, self.var, self.count = values
