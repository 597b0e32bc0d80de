"""Shared helpers: timing (median, min, max of several runs), targets, plain-text tables, test data."""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
TABLE2_SESSION = ROOT / "sample_sessions" / "paper-table2.h5"


def repo_path(path) -> str:
    """A path as results.json records it: relative to the repository root (`.venv/bin/python`,
    `configs/gsaa.yaml`), so that the file names nothing outside the repository; a path outside
    it is recorded by its name alone."""
    p = Path(os.path.abspath(path))
    for base in (ROOT, Path(os.path.abspath(ROOT))):
        try:
            return p.relative_to(base).as_posix()
        except ValueError:
            pass
    return p.name


# ---------------------------------------------------------------- statistics and timing

def spread(values) -> dict:
    """median, min and max of a list of numbers (and how many there were)."""
    v = np.asarray(list(values), dtype=np.float64)
    if v.size == 0:
        return {"median": None, "min": None, "max": None, "n": 0}
    return {"median": float(np.median(v)), "min": float(v.min()), "max": float(v.max()), "n": int(v.size)}


def time_calls(fn: Callable[[], object], repeats: int, inner: int = 1, warmup: int = 1) -> dict:
    """Seconds per call of fn: `repeats` timings of `inner` back-to-back calls each, after `warmup`
    untimed calls; returns spread() of the per-call times."""
    for _ in range(warmup):
        fn()
    per_call = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(inner):
            fn()
        per_call.append((time.perf_counter() - t0) / inner)
    out = spread(per_call)
    out["inner"] = inner
    return out


def calls_for(fn: Callable[[], object], budget_s: float, cap: int = 10_000) -> int:
    """How many calls of fn fill about budget_s. fn is called once or twice (untimed for the
    caller's purposes: this is also the warm-up); a first call longer than the budget means 1."""
    t0 = time.perf_counter()
    fn()
    dt = time.perf_counter() - t0
    if dt < budget_s:
        t0 = time.perf_counter()
        fn()
        dt = time.perf_counter() - t0
    return int(max(1, min(cap, budget_s / max(dt, 1e-7))))


def target(text: str, value, met: bool, **extra) -> dict:
    out = {"target": text, "value": value, "met": bool(met)}
    out.update(extra)
    return out


# ---------------------------------------------------------------- tables

def _cell(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        if not np.isfinite(v):
            return str(v)
        a = abs(v)
        if a == 0:
            return "0"
        if a >= 1e5 or a < 1e-3:
            return f"{v:.3g}"
        if a >= 100:
            return f"{v:.0f}"
        if a >= 10:
            return f"{v:.1f}"
        return f"{v:.3g}" if a < 1 else f"{v:.2f}"
    return str(v)


def table(title: str, header: list[str], rows: list[list]) -> str:
    cells = [[_cell(v) for v in r] for r in rows]
    widths = [max(len(h), *(len(r[i]) for r in cells)) if cells else len(h) for i, h in enumerate(header)]
    line = "  ".join("-" * w for w in widths)
    out = [title, line, "  ".join(h.rjust(w) if i else h.ljust(w) for i, (h, w) in enumerate(zip(header, widths,
                                                                                                  strict=True)))]
    out.append(line)
    for r in cells:
        out.append("  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(r, widths, strict=True))))
    out.append(line)
    return "\n".join(out)


def mmm(d: dict | None, scale: float = 1.0) -> str:
    """'median [min, max]' of a spread() dict, scaled."""
    if not d or d.get("median") is None:
        return "-"
    return f"{_cell(d['median'] * scale)} [{_cell(d['min'] * scale)}, {_cell(d['max'] * scale)}]"


# ---------------------------------------------------------------- data

def tiled_indices(n_base: int, N: int) -> np.ndarray:
    """Indices into a session of n_base samples (ordered hole by hole, as the simulator writes
    them) giving N samples: evenly spaced samples below n_base (every hole keeps N / n_base of
    its own), the session repeated (np.arange(N) % n_base) above. Every sample keeps its own hole
    label, so the number of groups (10) and hole pairs (45) stays that of the session."""
    if N <= n_base:
        return (np.arange(N) * n_base) // N
    return np.arange(N) % n_base


def tiled_arrays(session, N: int):
    """(readings, hole, placement) of N samples tiled from `session` (see tiled_indices)."""
    idx = tiled_indices(session.n_samples, N)
    return (np.ascontiguousarray(session.readings[idx]), np.ascontiguousarray(session.hole[idx]),
            np.ascontiguousarray(session.placement[idx]))


def random_population(rng: np.random.Generator, half_widths: np.ndarray, P: int) -> np.ndarray:
    """(P, 5J) error vectors drawn uniformly in +-half_widths (the default search box)."""
    return rng.uniform(-half_widths, half_widths, size=(P, half_widths.size))


# ---------------------------------------------------------------- contention

def _busy_s() -> float | None:
    try:
        with open("/proc/stat") as f:
            parts = f.readline().split()
    except OSError:
        return None
    v = [int(x) for x in parts[1:]]
    busy = v[0] + v[1] + v[2] + sum(v[5:8])   # user nice system irq softirq steal
    return busy / os.sysconf("SC_CLK_TCK")


def _own_s() -> float:
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


class CpuMonitor:
    """CPU seconds used by other processes while a section ran: the machine has two cores, and a
    parallel kernel that shares them with another busy process slows down by far more than 2x."""

    def __enter__(self) -> CpuMonitor:
        self.t0, self.busy0, self.own0 = time.perf_counter(), _busy_s(), _own_s()
        self.load0 = os.getloadavg()[0]
        return self

    def __exit__(self, *exc) -> None:
        self.wall_s = time.perf_counter() - self.t0
        busy1 = _busy_s()
        self.own_cpu_s = _own_s() - self.own0
        self.other_cpu_s = (None if busy1 is None or self.busy0 is None
                            else max(0.0, busy1 - self.busy0 - self.own_cpu_s))
        self.load1 = os.getloadavg()[0]

    def to_dict(self) -> dict:
        other = self.other_cpu_s
        return {"wall_s": self.wall_s, "own_cpu_s": self.own_cpu_s, "other_processes_cpu_s": other,
                "other_processes_cores": None if other is None else other / max(self.wall_s, 1e-9),
                "loadavg_1min_start": self.load0, "loadavg_1min_end": self.load1}


def wait_for_quiet(max_wait_s: float, threshold_cores: float = 0.25, window_s: float = 0.5) -> dict:
    """Sleep in windows of window_s until other processes use less than threshold_cores, at most
    max_wait_s; returns what was seen (the benchmark cannot make a shared machine quiet)."""
    t0 = time.perf_counter()
    other = None
    while True:
        b0, o0 = _busy_s(), _own_s()
        if b0 is None:
            return {"waited_s": 0.0, "quiet": None, "other_processes_cores": None}
        time.sleep(window_s)
        b1, o1 = _busy_s(), _own_s()
        other = max(0.0, (b1 - b0) - (o1 - o0)) / window_s
        waited = time.perf_counter() - t0
        if other < threshold_cores or waited >= max_wait_s:
            return {"waited_s": waited, "quiet": other < threshold_cores, "other_processes_cores": other,
                    "threshold_cores": threshold_cores}
