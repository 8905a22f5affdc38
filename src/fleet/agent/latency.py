"""Sense-to-command latency and cycle time, as docs/design.md ("Timing and latency") defines them.

On each accepted command that answers a sample, latency = ``now_ns - answers_stamp_ns`` on the
agent's own monotonic clock (no clock sync between laptops needed); cycle time = interval between
successive such commands. Both live in bounded windows (the newest ``window`` values) so a
long run keeps constant memory. Times in integer ns inside, milliseconds in reports.
"""

from __future__ import annotations

import json
import math
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["LatencyRecorder", "Percentiles", "write_summary"]


@dataclass(frozen=True)
class Percentiles:
    """p50, p99 and max (ms) of a window of ``n`` values; all 0 when empty."""

    n: int
    p50_ms: float
    p99_ms: float
    max_ms: float

    def as_json(self) -> dict[str, float]:
        """``{"p50", "p99", "max"}`` in ms, rounded to µs."""
        return {
            "p50": round(self.p50_ms, 3),
            "p99": round(self.p99_ms, 3),
            "max": round(self.max_ms, 3),
        }


class _Window:
    """The newest ``size`` values (int ns) in a preallocated ring: no per-value allocation,
    and a view for the percentiles instead of a copy of a deque."""

    def __init__(self, size: int) -> None:
        self._buf = np.zeros(size, dtype=np.int64)
        self._next = 0
        self._full = False

    def append(self, value_ns: int) -> None:
        self._buf[self._next] = value_ns
        self._next += 1
        if self._next == self._buf.size:
            self._next, self._full = 0, True

    def values(self) -> np.ndarray:
        """The values held, in no particular order (a view: read it under the caller's lock)."""
        return self._buf if self._full else self._buf[: self._next]

    def in_order(self) -> np.ndarray:
        """The values held, oldest first (a copy)."""
        if not self._full:
            return self._buf[: self._next].copy()
        return np.concatenate((self._buf[self._next :], self._buf[: self._next]))


def _percentiles(values_ns: np.ndarray) -> Percentiles:
    """p50, p99 (linear interpolation between the nearest ranks, numpy's default) and max.

    The status asks for them twice a second over windows of 10,000: the ranks are picked
    with one ``np.partition`` (linear time) rather than ``np.percentile``'s full sort."""
    n = int(values_ns.size)
    if not n:
        return Percentiles(0, 0.0, 0.0, 0.0)
    ranks = [(q * (n - 1), math.floor(q * (n - 1))) for q in (0.5, 0.99)]
    kth = sorted({k for _x, lo in ranks for k in (lo, min(lo + 1, n - 1))} | {n - 1})
    part = np.partition(values_ns, kth)
    p50, p99 = (
        float(part[lo]) + (float(part[min(lo + 1, n - 1)]) - float(part[lo])) * (x - lo)
        for x, lo in ranks
    )
    return Percentiles(n, p50 / 1e6, p99 / 1e6, float(part[n - 1]) / 1e6)


class LatencyRecorder:
    """Bounded windows of sense-to-command latency and cycle time (thread-safe).

    Args:
        window: how many of the newest values each window keeps.
    """

    def __init__(self, window: int = 10_000) -> None:
        if window < 1:
            raise ValueError(f"window must be >= 1, got {window}")
        self._lock = threading.Lock()
        self._latency = _Window(window)
        self._cycle = _Window(window)
        self._last_ns: int | None = None
        self.samples = 0

    def record(self, now_ns: int, latency_ns: int) -> None:
        """One accepted command at ``now_ns`` whose sense-to-command latency is ``latency_ns``."""
        with self._lock:
            self._latency.append(latency_ns)
            if self._last_ns is not None:
                self._cycle.append(now_ns - self._last_ns)
            self._last_ns = now_ns
            self.samples += 1

    def latency(self) -> Percentiles:
        """Sense-to-command latency over the window."""
        with self._lock:
            return _percentiles(self._latency.values())

    def cycle(self) -> Percentiles:
        """Cycle time over the window."""
        with self._lock:
            return _percentiles(self._cycle.values())

    def summary(self, **extra: Any) -> dict[str, Any]:
        """A JSON-ready summary: ``extra``, samples, latency, cycle and raw windows (ms)."""
        out: dict[str, Any] = dict(extra)
        out["samples"] = self.samples
        out["latency_ms"] = self.latency().as_json()
        out["cycle_ms"] = self.cycle().as_json()
        # The raw windows let a run pool every robot's values into fleet-wide percentiles.
        with self._lock:
            out["latency_samples_ms"] = [
                round(v / 1e6, 4) for v in self._latency.in_order().tolist()
            ]
            out["cycle_samples_ms"] = [round(v / 1e6, 4) for v in self._cycle.in_order().tolist()]
        return out


def write_summary(path: Path, summary: dict[str, Any]) -> None:
    """Write ``summary`` as indented JSON to ``path`` (parents created), atomically."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    tmp.replace(path)
