"""Subprocess probe: the peak RSS (VmHWM after resetting it; ru_maxrss too) before and after building an Objective of N
samples (tiled from the Table 2 session) and evaluating a population of P.

    python -m benchmarks.rss_probe N P

Prints one JSON object (KiB, as Linux reports ru_maxrss)."""

from __future__ import annotations

import json
import os
import resource
import sys

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


def main() -> None:
    import numpy as np

    from benchmarks.common import TABLE2_SESSION, random_population, tiled_arrays
    from ccmma_cli.arm import load_arm
    from ccmma_cli.objective import Objective
    from ccmma_cli.session import read_session
    from ccmma_cli.settings import load_optimizer

    N, P = int(sys.argv[1]), int(sys.argv[2])
    session = read_session(TABLE2_SESSION)
    arm = load_arm(session.arm_name)
    half = load_optimizer(None).bounds.half_widths(arm.n_joints)
    small = Objective.from_session(arm, session)
    small.evaluate(np.zeros((2, 5 * arm.n_joints)))        # load the kernels before the baseline
    readings, hole, placement = tiled_arrays(session, N)
    pop = random_population(np.random.default_rng(0), half, P)
    reset = reset_hwm()
    before, rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, status_kib("VmRSS")
    obj = Objective(arm, readings, hole, placement, session.board_positions_mm)
    obj.evaluate(pop)
    after, rss1, hwm = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, status_kib("VmRSS"), status_kib("VmHWM")
    print(json.dumps({"N": N, "P": P, "maxrss_before_kib": before, "maxrss_after_kib": after,
                      "rss_before_kib": rss0, "rss_after_kib": rss1, "hwm_after_kib": hwm, "hwm_was_reset": reset,
                      "hwm_delta_kib": (hwm - rss0) if reset and hwm is not None and rss0 is not None
                      else after - before}))


def reset_hwm() -> bool:
    """Reset the process's peak RSS (VmHWM) to its current RSS (Linux: clear_refs 5)."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def status_kib(key: str) -> int | None:
    """A KiB field of /proc/self/status (VmRSS, VmHWM)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(key + ":"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


if __name__ == "__main__":
    main()
