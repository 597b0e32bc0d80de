"""Identified errors at 500 samples against the code before issue 14 (commit 2e263a6, the
first parent of the issue-14 merge), and both against the minimum itself.

    .venv/bin/python -m benchmarks.scale_agreement [SEEDS] [SESSION.h5 ...]

The old code is taken from git (`git archive 2e263a6 ccmma_cli configs` into a temporary folder,
put first on PYTHONPATH); each calibration runs in its own subprocess. The minimum is the
current polish from the current result with every tolerance at 1e-15, then three Gauss-Newton
steps on the analytic factor. One JSON line per session and seed: the largest relative
difference old-new over the identified errors, and the distances old-min, new-min in units of
each parameter's standard uncertainty and relative; and the old code's distance from the
minimum when its polish is run to the end (every MINPACK tolerance 1e-15: `old_tight`), which
tells its method's minimum from where its ftol test happened to stop it. Then, for each of the
three results, the arbiter that shares no code with either: the Newton step to the stationary
point of F from the complex-step gradient of the numpy twin (`reference.objective_gradient`),
relative and in sigmas (`newton_rel_sigma`)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
OLD = "2e263a6"
SESSIONS = ("paper-table2", "compact-two-placements", "paper-outliers", "paper-two-placements")
_ONE = """
import json, sys
import numpy as np
import ccmma_cli
from ccmma_cli import calibration
from ccmma_cli.arm import load_arm
from ccmma_cli.session import read_session
from ccmma_cli.settings import load_optimizer
s = read_session(sys.argv[1])
cfg = load_optimizer(sys.argv[3] if len(sys.argv) > 3 else None)
cal = calibration.calibrate(load_arm(s.arm_name), s, cfg, seed=int(sys.argv[2]))
print(json.dumps({"where": ccmma_cli.__file__, "x": cal.errors.ravel().tolist(),
                  "identified": list(cal.identifiability.identified), "sigma": cal.uncertainty,
                  "excluded": np.flatnonzero(~cal.used).tolist()}))
"""


def _calibrate(session: Path, seed: int, pythonpath: str | None, config: Path | None = None) -> dict:
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    if pythonpath:
        env["PYTHONPATH"] = pythonpath
    extra = [] if config is None else [str(config)]
    out = subprocess.run([sys.executable, "-c", _ONE, str(session), str(seed), *extra], env=env,
                         cwd=tempfile.gettempdir(), capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    import numpy as np

    from ccmma_cli import polish, reference
    from ccmma_cli.arm import load_arm
    from ccmma_cli.objective import Objective
    from ccmma_cli.session import read_session
    from ccmma_cli.settings import PolishSettings
    seeds = [int(v) for v in (sys.argv[1] if len(sys.argv) > 1 else "0,1").split(",")]
    paths = [Path(p).resolve() for p in sys.argv[2:]] or [ROOT / "sample_sessions" / f"{n}.h5" for n in SESSIONS]
    with tempfile.TemporaryDirectory() as old:
        archive = subprocess.run(["git", "archive", OLD, "ccmma_cli", "configs"], cwd=ROOT, capture_output=True,
                                 check=True).stdout
        subprocess.run(["tar", "-x", "-C", old], input=archive, check=True)
        # the old code again with its polish run to the end (every MINPACK tolerance 1e-15): where
        # its own method converges, free of where its ftol test happened to stop it
        tight = Path(old) / "tight.yaml"
        text = (Path(old) / "configs" / "gsaa.yaml").read_text()
        assert "ftol: 1.0e-12" in text and "max_nfev: 200" in text
        tight.write_text(text.replace("ftol: 1.0e-12", "ftol: 1.0e-15").replace("max_nfev: 200", "max_nfev: 1000"))
        for path in paths:
            for seed in seeds:
                o, n = _calibrate(path, seed, old), _calibrate(path, seed, None)
                ot = _calibrate(path, seed, old, tight)
                assert o["where"].startswith(old) and ot["where"].startswith(old) and not n["where"].startswith(old)
                s = read_session(path)
                arm = load_arm(s.arm_name)
                keep = np.ones(s.n_samples, bool)
                keep[n["excluded"]] = False
                used = (s.readings[keep], s.hole[keep], s.placement[keep])
                obj = Objective(arm, *used, s.design_board)
                free = np.array([arm.parameter_names.index(k) for k in n["identified"]])
                xo, xn, xt = np.array(o["x"]), np.array(n["x"]), np.array(ot["x"])
                x_min = polish.polish(obj, xn, free, PolishSettings(ftol=1e-15, max_nfev=500)).x
                for _ in range(3):
                    R = polish.compressed_problem(obj, x_min, free)
                    x_min = x_min.copy()
                    x_min[free] += np.linalg.solve(R[:free.size, :free.size], -R[:free.size, free.size])
                sig = np.array([n["sigma"][k] for k in n["identified"]])
                # the arbiter that shares nothing with either code: the Newton step from the
                # complex-step gradient of F on the numpy twin, in the metric of J^T J at x_min
                R = polish.compressed_problem(obj, x_min, free)
                hessian = 2.0 * R[:free.size, :free.size].T @ R[:free.size, :free.size]

                def newton(x, s=s, arm=arm, used=used, free=free, hessian=hessian, sig=sig):
                    g = reference.objective_gradient(*used, s.design_board, arm.revolute, arm.nominal, arm.tool_mm,
                                                     x, free)
                    step = np.linalg.solve(hessian, -g)
                    return float(np.max(np.abs(step) / np.abs(x[free]))), float(np.max(np.abs(step) / sig))

                def rel(a, b, free=free):
                    return float(np.max(np.abs(a[free] - b[free]) / np.abs(b[free])))

                def sigmas(a, b, free=free, sig=sig):
                    return float(np.max(np.abs(a[free] - b[free]) / sig))
                print(json.dumps({"session": path.name, "seed": seed,
                                  "same_sets": o["identified"] == n["identified"] and o["excluded"] == n["excluded"],
                                  "rel_old_new": rel(xo, xn), "sigma_old_new": sigmas(xo, xn),
                                  "rel_old_min": rel(xo, x_min), "sigma_old_min": sigmas(xo, x_min),
                                  "rel_new_min": rel(xn, x_min), "sigma_new_min": sigmas(xn, x_min),
                                  "old_tight_same_sets": ot["identified"] == n["identified"]
                                  and ot["excluded"] == n["excluded"],
                                  "rel_old_tight_min": rel(xt, x_min), "sigma_old_tight_min": sigmas(xt, x_min),
                                  "newton_rel_sigma": {"old": newton(xo), "new": newton(xn), "old_tight": newton(xt)}}),
                      flush=True)


if __name__ == "__main__":
    main()
