"""Small sample statistics for timing and latency reports."""

from __future__ import annotations

import numpy as np

#: Percentiles every report gives.
PERCENTILES = (50, 90, 99)


class Timings:
    """An append-only sample of durations (or ages), with percentile summaries.

    Parameters
    ----------
    max_samples : int
        Samples kept at most (later ones are counted but not stored). Default 2,000,000.
    """

    def __init__(self, max_samples: int = 2_000_000):
        self._values: list[float] = []
        self._max = int(max_samples)
        self.count = 0

    def add(self, value: float) -> None:
        self.count += 1
        if len(self._values) < self._max:
            self._values.append(float(value))

    @property
    def values(self) -> np.ndarray:
        return np.asarray(self._values, dtype=float)

    def summary(self) -> dict:
        """``{'n': ..., 'mean': ..., 'p50': ..., 'p90': ..., 'p99': ..., 'max': ...}`` (empty sample: n only)."""
        v = self.values
        if v.size == 0:
            return {"n": 0}
        out = {"n": int(v.size), "mean": float(v.mean())}
        for p in PERCENTILES:
            out[f"p{p}"] = float(np.percentile(v, p))
        out["max"] = float(v.max())
        return out

    def describe(self, *, scale: float = 1.0, unit: str = "") -> str:
        """``'p50 0.12 / p90 0.15 / p99 0.3 / max 1.2 ms (n = 1000)'``, values multiplied by ``scale``."""
        s = self.summary()
        if s["n"] == 0:
            return "no samples"
        parts = " / ".join(f"p{p} {s[f'p{p}'] * scale:.3g}" for p in PERCENTILES)
        return f"{parts} / max {s['max'] * scale:.3g} {unit} (n = {s['n']})".replace("  ", " ")
