"""Subprocess probe: where one `calibrate` of a large session spends its time, in one process.

    python -m benchmarks.scale_probe SESSION.h5

Prints one JSON object of seconds: reading the session, building objectives (sorting, sin/cos;
the outlier rounds rebuild them), the rank analyses, the GSAA, the polish, the uncertainty, the
statistics, and the rest of calibrate(); the process CPU time of each (key `cpu`: on two threads
a phase whose CPU time is about its wall time ran on one core, the serial part of Amdahl's law);
plus the peak RSS (KiB) and numba's thread count."""

from __future__ import annotations

import json
import os
import resource
import sys
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


def main() -> None:
    import numba

    from ccmma_cli import calibration, gsaa, identify, objective
    from ccmma_cli.arm import load_arm
    from ccmma_cli.session import read_session
    from ccmma_cli.settings import load_optimizer

    acc: dict = {}
    cpu: dict = {}

    def timed(label, fn):
        def wrapped(*args, **kwargs):
            t0, c0 = time.perf_counter(), time.process_time()
            try:
                return fn(*args, **kwargs)
            finally:
                acc[label] = acc.get(label, 0.0) + time.perf_counter() - t0
                cpu[label] = cpu.get(label, 0.0) + time.process_time() - c0
        return wrapped

    identify.analyse = timed("rank_analysis", identify.analyse)
    identify.uncertainty = timed("uncertainty", identify.uncertainty)
    calibration.polish = timed("polish", calibration.polish)
    gsaa.Gsaa.solve = timed("gsaa", gsaa.Gsaa.solve)
    objective.Objective.__init__ = timed("objective_build", objective.Objective.__init__)
    objective.Objective.stats = timed("stats", objective.Objective.stats)
    session = timed("read_session", read_session)(sys.argv[1])
    arm = load_arm(session.arm_name)
    config = load_optimizer(None)
    t0, c0 = time.perf_counter(), time.process_time()
    calibration.calibrate(arm, session, config, seed=0)
    total = time.perf_counter() - t0
    cpu["calibrate_total"] = time.process_time() - c0
    inner = sum(v for k, v in acc.items() if k != "read_session")
    # objective builds inside the GSAA (its subset) are counted in both; report them as they are
    acc["calibrate_total"] = total
    acc["calibrate_other"] = total - inner
    acc["cpu"] = cpu
    acc["peak_rss_kib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    acc["numba_threads"] = numba.get_num_threads()
    print(json.dumps(acc))


if __name__ == "__main__":
    main()
