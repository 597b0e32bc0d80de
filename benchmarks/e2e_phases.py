"""Subprocess probe: where the wall time of one warm `ccmma calibrate` goes, in one fresh process.

    python -m benchmarks.e2e_phases SESSION.h5 OUT_NAME

Prints one JSON object of seconds. The command runs in-process through the typer app, exactly as
`python -m ccmma_cli calibrate SESSION -o OUT_NAME -q --force` would, with timers around:
- the dependency imports (the same statement as the end-to-end baseline);
- scipy.linalg (numba imports it at its first dispatch in any case, for BLAS) and scipy.optimize
  (least_squares for the polish), imported explicitly so that their cost is not booked elsewhere;
- ccmma's own modules;
- the first call of each numba kernel (loading it from the cache; the first one also builds
  numba's target context and typing registries, a per-process cost);
- calibrate() less those first calls (the computation), writing the outputs, rendering;
- what remains of the app call (typer: parsing and pydantic coercion of the options).
"""

from __future__ import annotations

import io
import json
import os
import sys
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


def _timer(acc: dict, label: str, fn, first_only: bool = False):
    def wrapped(*args, **kwargs):
        t0 = time.perf_counter()
        out = fn(*args, **kwargs)
        dt = time.perf_counter() - t0
        if not (first_only and label in acc):
            acc[label] = acc.get(label, 0.0) + dt
        return out
    return wrapped


def main() -> None:
    session, name = sys.argv[1], sys.argv[2]
    t = [time.perf_counter()]
    # the baseline statement of end_to_end.py
    import h5py  # noqa: F401
    import numba  # noqa: F401
    import numpy  # noqa: F401
    import rich  # noqa: F401
    import scipy  # noqa: F401
    import typer  # noqa: F401
    import yaml  # noqa: F401
    t.append(time.perf_counter())
    import scipy.linalg  # noqa: F401
    t.append(time.perf_counter())
    import scipy.optimize  # noqa: F401
    t.append(time.perf_counter())
    import ccmma_cli.cli as cli
    from ccmma_cli import _kernels, calibration, result
    t.append(time.perf_counter())
    acc: dict = {}
    for k in ("positions_population", "objective_population"):
        setattr(_kernels, k, _timer(acc, f"first_call_{k}", getattr(_kernels, k), first_only=True))
    calibration_fn = calibration.calibrate
    calibration.calibrate = _timer(acc, "calibrate_total", calibration_fn)
    result.write_calibration = _timer(acc, "write_outputs", result.write_calibration)
    cli._render_calibration = _timer(acc, "render", cli._render_calibration)
    stdout, sys.stdout = sys.stdout, io.StringIO()
    t0 = time.perf_counter()
    try:
        cli.app(["calibrate", session, "-o", name, "-q", "--force"], standalone_mode=False)
    finally:
        sys.stdout = stdout
    app_s = time.perf_counter() - t0
    first = sum(v for k, v in acc.items() if k.startswith("first_call_"))
    out = {"dependency_imports": t[1] - t[0], "scipy_linalg_import": t[2] - t[1],
           "scipy_optimize_import": t[3] - t[2], "ccmma_modules_import": t[4] - t[3],
           "numba_first_calls": first, **{k: v for k, v in acc.items() if k.startswith("first_call_")},
           "compute": acc["calibrate_total"] - first, "write_outputs": acc["write_outputs"],
           "render": acc["render"],
           "typer_and_rest": app_s - acc["calibrate_total"] - acc["write_outputs"] - acc["render"],
           "total_in_process": time.perf_counter() - t[0]}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
