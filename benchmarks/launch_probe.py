"""Subprocess probe: per-launch cost and P=200 x N=500 throughput under one numba threading layer.

    NUMBA_THREADING_LAYER=workqueue python -m benchmarks.launch_probe REPEATS

Prints one JSON object. Run by kernel.py, one process per layer (the layer is fixed at the first
parallel launch of a process)."""

from __future__ import annotations

import json
import os
import sys

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


def main() -> None:
    import numba
    import numpy as np

    from benchmarks.common import TABLE2_SESSION, calls_for, random_population, time_calls
    from ccmma_cli.arm import load_arm
    from ccmma_cli.objective import Objective
    from ccmma_cli.session import read_session
    from ccmma_cli.settings import load_optimizer

    repeats = int(sys.argv[1]) if len(sys.argv) > 1 else 7
    session = read_session(TABLE2_SESSION)
    arm = load_arm(session.arm_name)
    half = load_optimizer(None).bounds.half_widths(arm.n_joints)
    rng = np.random.default_rng(0)
    obj = Objective.from_session(arm, session)
    tiny = tiny_objective(arm, session)
    pop200 = random_population(rng, half, 200)
    pop2 = random_population(rng, half, 2)
    threads = numba.get_num_threads()
    out = {}
    for t in sorted({1, threads}):
        numba.set_num_threads(t)
        inner = calls_for(lambda: tiny.evaluate(pop2), 0.005, cap=500)
        out[f"tiny_{t}_threads_s"] = time_calls(lambda: tiny.evaluate(pop2), repeats, inner=inner, warmup=0)
        inner = calls_for(lambda: obj.evaluate(pop200), 0.01, cap=20)
        out[f"P200_N500_{t}_threads_s"] = time_calls(lambda: obj.evaluate(pop200), repeats, inner=inner, warmup=0)
    numba.set_num_threads(threads)
    out["threading_layer"] = numba.threading_layer()
    out["threads"] = threads
    print(json.dumps(out))


def tiny_objective(arm, session):
    """An objective of 20 samples (10 of each of holes 0 and 1, one pair): almost all launch."""
    import numpy as np

    from ccmma_cli.objective import Objective

    idx = np.concatenate([np.flatnonzero(session.hole == h)[:10] for h in (0, 1)])
    return Objective(arm, session.readings[idx], session.hole[idx], session.placement[idx],
                     session.board_positions_mm)


if __name__ == "__main__":
    main()
