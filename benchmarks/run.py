"""`make bench`: kernel throughput of the population objective, numba vs the numpy reference.

Writes benchmarks/results.json and prints a table. Every figure is the median of several runs
with its min and max; ratios are taken within the same run (absolute times drift here).
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numba
import numpy as np

from ccmma_cli import reference
from ccmma_cli.arm import PAPER_TABLE2, load_arm
from ccmma_cli.objective import Objective
from ccmma_cli.simulate import Placement, simulate_session

HERE = Path(__file__).resolve().parent


def timed(fn, repeats: int) -> dict:
    fn()  # warm-up (compilation, caches)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return {"median_s": float(np.median(times)), "min_s": float(np.min(times)), "max_s": float(np.max(times)),
            "repeats": repeats}


def kernel_throughput(P: int, N: int, repeats: int) -> dict:
    arm = load_arm("ccmma-4dof")
    session, _ = simulate_session(arm, PAPER_TABLE2, [Placement(700, -450, 0, 90)],
                                  poses_per_hole=N // 10, seed=0)
    obj = Objective.from_session(arm, session)
    pop = np.random.default_rng(0).normal(scale=1e-3, size=(P, 20))
    out = {}
    threads = numba.get_num_threads()
    for n_threads in sorted({1, threads}):
        numba.set_num_threads(n_threads)
        out[f"numba_{n_threads}_threads"] = timed(lambda: obj.evaluate(pop), repeats)
    numba.set_num_threads(threads)

    def numpy_reference():
        # the numpy twin: positions by 4x4 products for each individual, then the centroid form
        for e in pop[: max(1, P // 20)]:
            pos = reference.positions(session.readings, arm.revolute, arm.nominal, e.reshape(4, 5), arm.tool_mm)
            reference.objective(pos, session.hole, session.placement, session.board_positions_mm)

    ref = timed(numpy_reference, max(1, repeats // 5))
    scale = P / max(1, P // 20)  # the reference runs a twentieth of the population
    out["numpy_reference"] = {k: (v * scale if k.endswith("_s") else v) for k, v in ref.items()}
    for v in out.values():
        v["ns_per_position"] = v["median_s"] / (P * N) * 1e9
        v["evaluations_per_s"] = P / v["median_s"]
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    repeats = 5 if args.quick else 20
    res = {"machine": {"python": platform.python_version(), "numba": numba.__version__,
                       "numpy": np.__version__, "threads": numba.get_num_threads(),
                       "threading_layer": None},
           "kernel_P200_N500": kernel_throughput(200, 500, repeats)}
    res["machine"]["threading_layer"] = numba.threading_layer()
    (HERE / "results.json").write_text(json.dumps(res, indent=2) + "\n")
    print(f"{'kernel (P=200, N=500)':28s} {'median ms':>10s} {'ns/position':>12s} {'evals/s':>12s}")
    for name, v in res["kernel_P200_N500"].items():
        print(f"{name:28s} {v['median_s'] * 1e3:10.3f} {v['ns_per_position']:12.2f} {v['evaluations_per_s']:12.0f}")
    print(f"wrote {HERE / 'results.json'}")


if __name__ == "__main__":
    main()
