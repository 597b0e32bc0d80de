"""`make bench`: the benchmark suite of ccmma. Writes benchmarks/results.json and prints tables.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/run.py [--quick] [--only kernel,scaling,floor,end_to_end]

Sections (one top-level key each in results.json; every target as {"target", "value", "met"}):
1. kernel      throughput of Objective.evaluate at P=200 x N=500: numba parallel, numba on one
               thread, vectorized numpy (benchmarks/numpy_objective.py, checked against the kernel);
2. scaling     time per population evaluation for N = 100 .. 100,000 and P = 50, 200, 1,000; memory;
3. floor       time to the noise floor (1.01 F* of the true errors) on the Table 2 session and on a
               wide-theta session: GSAA, GSAA + LM polish, differential evolution, dual annealing,
               least_squares;
4. end_to_end  `ccmma calibrate` warm and cold against the dependency import time;
5. suite       global search on 4-, 6- and 7-axis problems (default and wide box, unknown encoder
               zeros, tool offsets): GSAA, GSAA + LM, DE, DE + LM, CMA-ES (the `bench` extra), LM from
               the nominal arm, multistart LM; tuning seeds 0-9 and unseen seeds 10-19 (benchmarks/suite.py).
6. scale       `ccmma calibrate` of 10^3 .. 10^6 simulated samples on 1 and 2 threads (wall, peak
               RSS, phases), `simulate`, `verify`, `measure` and `report` at 10^6 (quick: to 10^5).
7. uncertainty the stated uncertainty's Monte Carlo: 10,000 draws x 500 points (benchmarks/uncertainty.py).

Every figure is a median of several runs with its min and max; ratios are taken within one run
(absolute times drift on a shared two-core machine: each section records the CPU time other
processes used while it ran). --quick: fewer repeats and seeds, under 60 s.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

_OPENBLAS_AT_START = os.environ.get("OPENBLAS_NUM_THREADS")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")   # before numpy is imported: OpenBLAS threads fight numba's
_ROOT = Path(__file__).resolve().parent.parent
if str(_ROOT) not in sys.path:
    sys.path.insert(0, str(_ROOT))

SECTIONS = ("kernel", "scaling", "floor", "end_to_end", "suite", "scale", "uncertainty")


def _cpu() -> dict:
    """The CPU's model and the SIMD extensions numpy's and numba's code paths depend on (Linux:
    /proc/cpuinfo; elsewhere platform.processor())."""
    import platform
    try:
        text = open("/proc/cpuinfo").read()
    except OSError:
        return {"model": platform.processor(), "simd": None}
    fields = dict(line.split(":", 1) for line in text.splitlines() if ":" in line)
    fields = {k.strip(): v.strip() for k, v in fields.items()}
    flags = set((fields.get("flags") or fields.get("Features", "")).split())   # x86 / ARM
    simd = [f for f in ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512dq", "avx512vl") if f in flags]
    simd += [f for f in ("neon", "asimd", "sve") if f in flags]
    return {"model": fields.get("model name") or fields.get("CPU part"), "simd": simd}


def _machine() -> dict:
    import platform

    import h5py
    import numba
    import numpy as np
    import scipy

    from benchmarks.common import repo_path

    return {"python": platform.python_version(), "executable": repo_path(sys.executable),
            "platform": platform.platform(),
            "cpu_count": os.cpu_count(), "cpu": _cpu(), "numpy": np.__version__, "numba": numba.__version__,
            "scipy": scipy.__version__, "h5py": h5py.__version__, "numba_threads": numba.get_num_threads(),
            "threading_layer": None, "openblas_num_threads_at_start": _OPENBLAS_AT_START,
            "openblas_num_threads_set_at_start": _OPENBLAS_AT_START is not None,
            "openblas_num_threads_used": os.environ.get("OPENBLAS_NUM_THREADS"),
            "numba_threading_layer_env": os.environ.get("NUMBA_THREADING_LAYER"),
            "pythondontwritebytecode_env": os.environ.get("PYTHONDONTWRITEBYTECODE"),
            "loadavg_at_start": list(os.getloadavg())}


def main(argv=None) -> int:
    import argparse
    import json
    import time

    import numba

    from benchmarks import end_to_end, floor, kernel, scale, scaling, suite, uncertainty
    from benchmarks.common import HERE, CpuMonitor, table, wait_for_quiet

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats and seeds (under 60 s)")
    ap.add_argument("--only", default=",".join(SECTIONS), help="comma-separated sections to run")
    ap.add_argument("--output", default=str(HERE / "results.json"))
    ap.add_argument("--max-wait", type=float, default=None,
                    help="seconds to wait before each section for other processes to go quiet (default: full 20, "
                         "quick 0)")
    args = ap.parse_args(argv)
    only = [s.strip() for s in args.only.split(",") if s.strip()]
    unknown = sorted(set(only) - set(SECTIONS))
    if unknown:
        ap.error(f"unknown sections {unknown}; choose from {list(SECTIONS)}")
    modules = {"kernel": kernel, "scaling": scaling, "floor": floor, "end_to_end": end_to_end,
               "suite": suite, "scale": scale, "uncertainty": uncertainty}
    max_wait = args.max_wait if args.max_wait is not None else (0.0 if args.quick else 20.0)
    t_start = time.perf_counter()
    results: dict = {"machine": _machine(), "mode": "quick" if args.quick else "full"}
    for name in SECTIONS:
        if name not in only:
            continue
        quiet = wait_for_quiet(max_wait) if max_wait > 0 else None
        with CpuMonitor() as mon:
            res = modules[name].run(args.quick)
        res["section_cpu"] = mon.to_dict()
        res["section_cpu"]["wait_for_quiet"] = quiet
        results[name] = res
        print(modules[name].render(res))
        oc = res["section_cpu"]["other_processes_cores"]
        note = f"{name}: {mon.wall_s:.1f} s"
        if oc is not None:
            note += f"; other processes used {oc:.2f} cores meanwhile"
        if quiet is not None:
            note += (f"; waited {quiet['waited_s']:.1f} s for a quiet machine: "
                     f"{'found' if quiet['quiet'] else 'not found'}")
        print(f"   [{note}]\n", flush=True)
    results["machine"]["threading_layer"] = numba.threading_layer()
    results["machine"]["loadavg_at_end"] = list(os.getloadavg())
    results["total_wall_s"] = time.perf_counter() - t_start

    summary, rows = [], []
    for name in SECTIONS:
        for key, t in results.get(name, {}).get("targets", {}).items():
            summary.append({"section": name, "name": key, **t})
            v = t["value"]
            shown = f"{v:.3g}{' ' + t['unit'] if t.get('unit') else ''}" if isinstance(v, float) else str(v)
            oc = results[name]["section_cpu"]["other_processes_cores"]
            status = ("MET" if t["met"] else "NOT MET") + (" (proposed)" if t.get("proposed") else "")
            rows.append([f"{name}.{key}", status, shown,
                         "-" if oc is None else f"{oc:.2f}", t["target"]])
    results["targets"] = summary
    Path(args.output).write_text(json.dumps(results, indent=2, default=_json_default) + "\n")
    print(table(f"targets ({results['mode']} run, {results['total_wall_s']:.1f} s)",
                ["target", "status", "value", "other load", "requirement"], rows))
    print("   other load: cores' worth of CPU that other processes used while the section ran (of "
          f"{os.cpu_count()}); the figures are medians, the min of each is in the section tables")
    print(f"wrote {args.output}")
    return 0


def _json_default(o):
    import numpy as np

    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.bool_):
        return bool(o)
    raise TypeError(f"not JSON serializable: {type(o).__name__}")


if __name__ == "__main__":
    sys.exit(main())
