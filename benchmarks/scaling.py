"""Section 2: time per population evaluation against N and P, and peak memory.

Sessions of N samples are tiled from the Table 2 session (benchmarks.common.tiled_indices: every
sample keeps its own hole label, so there are always 10 groups and 45 hole pairs; below 500
samples every hole keeps N / 10 of its own). The cost of a sample does not depend on its values,
so tiling measures what a recorded session of that size would cost.

Memory: tracemalloc around building the Objective and one evaluate (numpy's allocations are
traced; the kernel allocates nothing), fitted by peak = a + b N + c P; and, in fresh subprocesses
(benchmarks.rss_probe), the process's ru_maxrss before and after.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tracemalloc

import numba
import numpy as np

from benchmarks.common import (
    ROOT,
    TABLE2_SESSION,
    calls_for,
    random_population,
    spread,
    table,
    target,
    tiled_arrays,
    time_calls,
)
from ccmma_cli.arm import load_arm
from ccmma_cli.objective import Objective
from ccmma_cli.session import read_session
from ccmma_cli.settings import load_optimizer

NS = (100, 500, 2_000, 10_000, 100_000)
PS = (50, 200, 1_000)
GROWTH_TARGET = 12.0
RSS_PROBES = ((100, 50), (100_000, 50), (100, 1_000), (100_000, 1_000))


def _traced(arm, session, N: int, pop: np.ndarray) -> dict:
    """tracemalloc bytes: the build's peak and what it keeps, then the first evaluate's peak on
    top of that (it allocates the scratch arrays of its population size) and what stays."""
    readings, hole, placement = tiled_arrays(session, N)
    tracemalloc.start()
    try:
        obj = Objective(arm, readings, hole, placement, session.board_positions_mm)
        kept, build_peak = tracemalloc.get_traced_memory()
        tracemalloc.reset_peak()
        obj.evaluate(pop)
        now, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    return {"build_peak": int(build_peak), "build_kept": int(kept), "evaluate_peak_extra": int(peak - kept),
            "evaluate_kept_extra": int(now - kept), "peak": int(max(build_peak, peak))}


def _rss_probe(N: int, P: int) -> dict:
    r = subprocess.run([sys.executable, "-m", "benchmarks.rss_probe", str(N), str(P)], cwd=ROOT,
                       capture_output=True, text=True, timeout=300)
    if r.returncode != 0:
        return {"N": N, "P": P, "error": (r.stderr.strip().splitlines() or ["failed"])[-1]}
    return json.loads(r.stdout.strip().splitlines()[-1])


def run(quick: bool) -> dict:
    session = read_session(TABLE2_SESSION)
    arm = load_arm(session.arm_name)
    half = load_optimizer(None).bounds.half_widths(arm.n_joints)
    rng = np.random.default_rng(1)
    pops = {P: random_population(rng, half, P) for P in PS}
    repeats = 3 if quick else 15
    budget = 0.005 if quick else 0.01
    cells = []
    for N in NS:
        readings, hole, placement = tiled_arrays(session, N)
        obj = Objective(arm, readings, hole, placement, session.board_positions_mm)
        for P in PS:
            def fn(obj=obj, pop=pops[P]):
                return obj.evaluate(pop)

            cells.append((N, P, obj, fn, calls_for(fn, budget)))
    times = {(N, P): [] for N, P, *_ in cells}
    # the repeats of a cell are spread over the whole section; within a repeat the N=10,000 and
    # N=100,000 cells of one P run back to back, so that each repeat gives a growth ratio of two
    # timings taken within a fraction of a second of each other (the host's noise comes in bursts
    # of seconds)
    paired = [c for P in PS for N in (10_000, 100_000) for c in cells if c[0] == N and c[1] == P]
    order = [c for c in cells if c[0] not in (10_000, 100_000)] + paired
    for _ in range(repeats):
        for N, P, _obj, fn, inner in order:
            times[(N, P)].append(time_calls(fn, 1, inner=inner, warmup=0)["median"])
    grid = []
    for N, P, obj, _fn, inner in cells:
        t = spread(times[(N, P)])
        t["inner"] = inner
        grid.append({"N": N, "P": P, "groups": obj.design.n_groups, "pairs": obj.design.n_pairs,
                     "seconds_per_evaluation": t, "ns_per_position": t["median"] / (N * P) * 1e9,
                     "traced_bytes": _traced(arm, session, N, pops[P])})
    cell = {(g["N"], g["P"]): g for g in grid}
    growth, growth_of_medians = {}, {}
    for P in PS:
        a, b = cell[(10_000, P)], cell[(100_000, P)]
        growth_of_medians[f"P={P}"] = b["seconds_per_evaluation"]["median"] / a["seconds_per_evaluation"]["median"]
        growth[f"P={P}"] = float(np.median(np.asarray(times[(100_000, P)]) / np.asarray(times[(10_000, P)])))
    # memory: the build is O(N) (nothing in it knows P), the evaluate O(P) (scratch of P rows);
    # an N x P term would show as evaluate memory that grows with N at fixed P
    build = {N: cell[(N, PS[0])]["traced_bytes"]["build_peak"] for N in NS}
    ev = {P: cell[(NS[-1], P)]["traced_bytes"]["evaluate_peak_extra"] for P in PS}
    ev_small_n = cell[(NS[0], PS[-1])]["traced_bytes"]["evaluate_peak_extra"]
    build_growth = build[NS[-1]] / build[10_000]
    ev_n_growth = ev[PS[-1]] / ev_small_n
    mem = {"bytes_per_sample_build_peak": {str(N): build[N] / N for N in NS},
           "bytes_per_sample_kept": cell[(NS[-1], PS[0])]["traced_bytes"]["build_kept"] / NS[-1],
           "bytes_per_individual_evaluate_peak": {str(P): ev[P] / P for P in PS},
           "build_peak_growth_N100000_over_N10000": build_growth,
           "evaluate_peak_N100000_over_N100_at_P1000": ev_n_growth,
           "peak_N100000_P1000_bytes": cell[(NS[-1], PS[-1])]["traced_bytes"]["peak"],
           "one_float_per_position_would_be_bytes": 8 * NS[-1] * PS[-1],
           "ru_maxrss_probes": [_rss_probe(N, P) for N, P in (RSS_PROBES[::3] if quick else RSS_PROBES)]}
    worst = max(growth.values())
    linear_mem = build_growth <= GROWTH_TARGET and ev_n_growth <= 1.1
    res = {"Ns": list(NS), "Ps": list(PS), "repeats": repeats, "numba_threads": numba.get_num_threads(),
           "session": "tiled from sample_sessions/paper-table2.h5 (own hole labels; 10 groups, 45 pairs)",
           "grid": grid, "growth_N100000_over_N10000": growth,
           "growth_N100000_over_N10000_ratio_of_medians": growth_of_medians, "memory": mem}
    res["targets"] = {
        "linear_growth": target(f"N=100,000 <= {GROWTH_TARGET:g}x N=10,000 per evaluation (worst P; median "
                                "of back-to-back pairs)", worst, worst <= GROWTH_TARGET, unit="x", per_P=growth,
                                ratio_of_medians=growth_of_medians),
        "memory_linear": target("memory O(N+P): build peak N=1e5/N=1e4 <= 12x; evaluate peak (P=1000) "
                                "N=1e5/N=100 <= 1.1x",
                                f"{build_growth:.2f}x, {ev_n_growth:.3f}x", linear_mem,
                                bytes_per_sample=build[NS[-1]] / NS[-1],
                                bytes_per_individual=ev[PS[-1]] / PS[-1]),
    }
    return res


def render(res: dict) -> str:
    cell = {(g["N"], g["P"]): g for g in res["grid"]}
    rows = []
    for N in res["Ns"]:
        row = [f"{N:,}"]
        for P in res["Ps"]:
            t = cell[(N, P)]["seconds_per_evaluation"]
            row.append(f"{t['median'] * 1e3:.3g} [{t['min'] * 1e3:.3g}, {t['max'] * 1e3:.3g}]")
        for P in res["Ps"]:
            row.append(f"{cell[(N, P)]['ns_per_position']:.2f}")
        tb = cell[(N, res["Ps"][-1])]["traced_bytes"]
        row += [f"{tb['build_peak'] / 2**20:.2f}", f"{tb['evaluate_peak_extra'] / 2**20:.3f}"]
        rows.append(row)
    header = (["N"] + [f"ms P={P} [min,max]" for P in res["Ps"]] + [f"ns/pos P={P}" for P in res["Ps"]]
              + ["build MiB", f"eval MiB P={res['Ps'][-1]}"])
    out = [table(f"2. scaling: time per population evaluation ({res['repeats']} repeats, "
                 f"{res['numba_threads']} threads; {res['session']}; tracemalloc peaks)", header, rows)]
    m = res["memory"]
    gm = res["growth_N100000_over_N10000_ratio_of_medians"]
    rows = [[f"time N=100,000 / N=10,000, {k} (median of pairs; ratio of medians)", f"{v:.2f}x; {gm[k]:.2f}x"]
            for k, v in res["growth_N100000_over_N10000"].items()]
    rows += [["build peak, bytes per sample (N=100,000)", f"{m['bytes_per_sample_build_peak']['100000']:.1f}"],
             ["kept by the Objective, bytes per sample", f"{m['bytes_per_sample_kept']:.1f}"],
             ["evaluate peak, bytes per individual (P=1,000)",
              f"{m['bytes_per_individual_evaluate_peak']['1000']:.1f}"],
             ["build peak N=100,000 / N=10,000", f"{m['build_peak_growth_N100000_over_N10000']:.2f}x"],
             ["evaluate peak P=1,000: N=100,000 / N=100", f"{m['evaluate_peak_N100000_over_N100_at_P1000']:.3f}x"],
             ["peak N=1e5 P=1000 (vs 8 bytes per position)",
              f"{m['peak_N100000_P1000_bytes'] / 2**20:.2f} MiB "
              f"(vs {m['one_float_per_position_would_be_bytes'] / 2**20:.0f} MiB)"]]
    for p in m["ru_maxrss_probes"]:
        if "error" in p:
            rows.append([f"subprocess N={p['N']:,} P={p['P']:,}", p["error"]])
        else:
            rows.append([f"subprocess N={p['N']:,} P={p['P']:,}: peak RSS added (VmHWM)",
                         f"+{p['hwm_delta_kib'] / 1024:.1f} MiB (peak {p['hwm_after_kib'] / 1024:.0f} MiB)"])
    out.append(table("   growth and memory", ["quantity", "value"], rows))
    return "\n".join(out)
