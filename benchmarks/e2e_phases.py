"""Subprocess probe: where the wall time of one warm `ccmma calibrate` goes, in one fresh process.

    python -m benchmarks.e2e_phases SESSION.h5 OUT_NAME

Prints one JSON object of seconds. The command runs in-process through ccmma's console-script
entry point (ccmma_cli.cli.main, with its garbage-collector settings), exactly as
`ccmma calibrate SESSION -o OUT_NAME -q --force` would, with timers around:
- the dependency imports (the same statement as the end-to-end baseline);
- scipy.linalg (numba imports it at its first dispatch in any case, for BLAS) and scipy.optimize
  (least_squares for the polish), imported explicitly so that their cost is not booked elsewhere;
- ccmma's own modules;
- reading the session, the arm and the optimizer config, and hashing the session;
- the first call of each numba kernel (loading it from the cache; the first one also builds
  numba's target context and typing registries, a per-process cost);
- calibrate() less those first calls (the computation), writing the outputs, rendering;
- what remains of the command (typer: parsing and pydantic coercion of the options).
The interpreter's start and exit are outside this process's view: end_to_end.py books them as
the subprocess's wall time less `total_in_process`.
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


def main() -> int:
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
    from ccmma_cli import _kernels, calibration, render, result, settings
    from ccmma_cli import session as session_mod
    t.append(time.perf_counter())
    acc: dict = {}
    # every caller looks these up as module attributes at call time (objective.py, kinematics.py,
    # and the calibrate command's imports inside its body), so replacing them intercepts each call
    for k in ("positions_population", "objective_population"):
        setattr(_kernels, k, _timer(acc, f"first_call_{k}", getattr(_kernels, k), first_only=True))
    calibration.calibrate = _timer(acc, "calibrate_total", calibration.calibrate)
    result.write_calibration = _timer(acc, "write_outputs", result.write_calibration)
    render.calibration = _timer(acc, "render", render.calibration)
    session_mod.read_session = _timer(acc, "read_inputs", session_mod.read_session)
    session_mod.session_sha256 = _timer(acc, "read_inputs", session_mod.session_sha256)
    settings.load_optimizer = _timer(acc, "read_inputs", settings.load_optimizer)
    cli._arm = _timer(acc, "read_inputs", cli._arm)
    stdout, sys.stdout = sys.stdout, io.StringIO()
    argv, sys.argv = sys.argv, ["ccmma", "calibrate", session, "-o", name, "-q", "--force"]
    t0 = time.perf_counter()
    rc = 0
    try:
        cli.main()
    except SystemExit as exc:
        rc = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    finally:
        sys.stdout, sys.argv = stdout, argv
    app_s = time.perf_counter() - t0
    if rc != 0:
        print(f"ccmma calibrate {session} exited with {rc}", file=sys.stderr)
        return rc
    first = sum(v for k, v in acc.items() if k.startswith("first_call_"))
    booked = acc["calibrate_total"] + acc["write_outputs"] + acc["render"] + acc["read_inputs"]
    out = {"dependency_imports": t[1] - t[0], "scipy_linalg_import": t[2] - t[1],
           "scipy_optimize_import": t[3] - t[2], "ccmma_modules_import": t[4] - t[3],
           "read_inputs": acc["read_inputs"],
           "numba_first_calls": first, **{k: v for k, v in acc.items() if k.startswith("first_call_")},
           "compute": acc["calibrate_total"] - first, "write_outputs": acc["write_outputs"],
           "render": acc["render"], "typer_and_rest": app_s - booked,
           "total_in_process": time.perf_counter() - t[0]}
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
