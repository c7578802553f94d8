"""Per-stage timings of the loop: fixed-size rings of durations, summarized on demand."""

from __future__ import annotations

import numpy as np

#: The daemon's own stages, in cycle order (``cycle`` is the whole compute of a tick).
STAGES = ("inputs", "controller", "supervisor", "filter", "adapter", "publish", "cycle")


def percentiles(values: np.ndarray, qs: tuple[float, ...]) -> list[float]:
    """Percentiles ``qs`` (0-100) of ``values``, linear interpolation as ``np.percentile``.

    One sort instead of ``np.percentile``: measured here on 2048 samples, 15 us against 170 us,
    and this runs inside the loop (the status message, 10 times a second).
    """
    v = np.sort(values)
    n = v.size
    out = []
    for q in qs:
        x = q / 100.0 * (n - 1)
        lo = int(x)
        hi = min(lo + 1, n - 1)
        out.append(float(v[lo] + (v[hi] - v[lo]) * (x - lo)))
    return out


class StageTimes:
    """Durations [ns] of named stages over the last ``window`` cycles.

    Adding a value is an array store; percentiles are computed only by :meth:`stats` /
    :meth:`summary`. Stage names not given at construction (the controller's own ``stage_us``
    keys) get a ring on first use.
    """

    def __init__(self, stages: tuple[str, ...] = STAGES, window: int = 1024) -> None:
        self.window = window
        self._rings: dict[str, np.ndarray] = {}
        self._count: dict[str, int] = {}
        for s in stages:
            self._new(s)

    def _new(self, name: str) -> None:
        self._rings[name] = np.zeros(self.window, dtype=np.float64)
        self._count[name] = 0

    def add_ns(self, name: str, dt_ns: int) -> None:
        """Record one duration [ns] of stage ``name``."""
        ring = self._rings.get(name)
        if ring is None:
            self._new(name)
            ring = self._rings[name]
        i = self._count[name]
        ring[i % self.window] = dt_ns
        self._count[name] = i + 1

    def add_us(self, name: str, dt_us: float) -> None:
        """Record one duration [us] (the controller reports its stages in us)."""
        self.add_ns(name, int(dt_us * 1e3))

    def count(self, name: str) -> int:
        """How many durations of ``name`` were recorded in total."""
        return self._count.get(name, 0)

    def values_us(self, name: str) -> np.ndarray:
        """The durations [us] of ``name`` in the window (unordered copy)."""
        n = min(self._count.get(name, 0), self.window)
        return self._rings[name][:n] * 1e-3 if n else np.zeros(0)

    def stats(self, name: str) -> dict[str, float]:
        """``{p50, p99, max}`` [us] of ``name`` over the window (zeros when empty)."""
        n = min(self._count.get(name, 0), self.window)
        if n == 0:
            return {"p50": 0.0, "p99": 0.0, "max": 0.0}
        v = self._rings[name][:n]
        p50, p99, top = percentiles(v, (50.0, 99.0, 100.0))
        return {"p50": round(p50 * 1e-3, 1), "p99": round(p99 * 1e-3, 1),
                "max": round(top * 1e-3, 1)}

    def summary(self) -> dict[str, dict[str, float]]:
        """:meth:`stats` of every stage with data."""
        return {k: self.stats(k) for k in self._rings if self._count[k]}


class Ring:
    """A fixed-size ring of float samples (period errors, latencies) with percentiles."""

    def __init__(self, window: int = 2048) -> None:
        self._buf = np.zeros(window)
        self._n = 0

    def add(self, x: float) -> None:
        """Record one sample."""
        self._buf[self._n % self._buf.size] = x
        self._n += 1

    def values(self) -> np.ndarray:
        """The samples in the window (unordered view)."""
        return self._buf[: min(self._n, self._buf.size)]

    def percentiles(self, qs: tuple[float, ...]) -> list[float]:
        """Percentiles ``qs`` (0-100) of the window; zeros when empty."""
        v = self.values()
        if v.size == 0:
            return [0.0 for _ in qs]
        return percentiles(v, qs)
