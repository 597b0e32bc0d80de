"""Section 4: `ccmma calibrate` end to end, against importing ccmma's dependencies alone.

Subprocesses of the same interpreter (sys.executable), from the repository root:
- warm: `python -m ccmma_cli calibrate sample_sessions/paper-table2.h5 -o TMP/x -q --force` after
  one untimed warm-up run (the numba cache in ccmma_cli/__pycache__ is then current; --quick warms
  up with the cache probe below instead);
- imports: `python -c 'import numpy, numba, scipy, h5py, typer, rich, yaml'`;
  warm and import runs alternate, so a burst of load from elsewhere hits both;
- cold: the same calibrate with NUMBA_CACHE_DIR set to a fresh empty folder; compile = cold - warm;
- warm with NUMBA_NUM_THREADS=1 (not a target, full run only: on a shared two-core machine a
  parallel launch waits for a descheduled worker);
- warm with --no-polish (full run only): the same without importing scipy.optimize (and without
  the LM, about 4 ms), to show what the polish's import costs;
- the stack floor: `python benchmarks/stack_floor_cli.py run SESSION OUT.yaml`, a typer command
  that uses each dependency as the brief prescribes and does none of ccmma's work: it reads the
  session with h5py, calls one cached parallel @njit kernel, imports scipy.optimize (the LM
  polish's dependency), prints a rich table and writes a YAML file, with the garbage-collector
  settings of ccmma's console script. numba's per-process set-up at the first dispatch builds its
  typing registries and imports scipy.linalg, typer imports pydantic to coerce options, and
  `import scipy` is lazy: the baseline statement includes none of these. It alternates with the
  others, after its own untimed warm-up.
The spec's target (warm <= 1.5x the imports) is below that floor: the floor alone is about 2.3x
the imports on this machine. The benchmark reports the spec's ratio as its target and, as the
proposed replacement, what ccmma adds above the floor against the spec's own allowance for it:
warm - floor <= (1.5 - 1) x imports (docs/DESIGN.md, "Start-up time").
Where the time goes: benchmarks/e2e_phases.py, one fresh process per run (full run only), each
phase timed; the interpreter's start and exit are that process's wall time less what it timed.
Also, full run only: `python -c 'import ccmma_cli.cli, ccmma_cli.calibration, ...'` (ccmma's own
imports), the first kernel calls of a fresh process (loading the cache), and calibrate() called
in this process (the computation itself).
Before timing, ccmma_cli/ is byte-compiled (`compileall`), as installing a wheel does: with
PYTHONDONTWRITEBYTECODE set (it is on the benchmark machine) an editable install would otherwise
compile ccmma's modules from source in every run.
"""

from __future__ import annotations

import compileall
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.common import HERE, ROOT, TABLE2_SESSION, mmm, spread, table, target
from ccmma_cli.arm import load_arm
from ccmma_cli.calibration import calibrate
from ccmma_cli.session import read_session
from ccmma_cli.settings import load_optimizer

WARM_RATIO_TARGET = 1.5
COLD_TARGET_S = 10.0
IMPORTS = "import numpy, numba, scipy, h5py, typer, rich, yaml"
CCMMA_IMPORTS = ("import ccmma_cli.cli, ccmma_cli.calibration, ccmma_cli.result, ccmma_cli.session, "
                 "ccmma_cli.settings")
CACHE_PROBE = """
import json, time
t0 = time.perf_counter()
import numpy as np
from ccmma_cli.arm import load_arm
from ccmma_cli.objective import Objective
from ccmma_cli.session import read_session
s = read_session(%r)
obj = Objective.from_session(load_arm(s.arm_name), s)
t1 = time.perf_counter()
obj.evaluate(np.zeros((2, obj.n_params)))
t2 = time.perf_counter()
obj.positions(np.zeros((2, obj.n_params)))
t3 = time.perf_counter()
print(json.dumps({"imports_and_setup_s": t1 - t0, "first_evaluate_s": t2 - t1, "first_positions_s": t3 - t2}))
"""


def _run(cmd: list[str], env: dict | None = None) -> tuple[float, str]:
    """Wall seconds and stdout of one subprocess from the repository root; a failure raises."""
    t0 = time.perf_counter()
    r = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    dt = time.perf_counter() - t0
    if r.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({r.returncode}): {r.stderr.strip()[-500:]}")
    return dt, r.stdout


def _timed_run(cmd: list[str], env: dict | None = None) -> float:
    return _run(cmd, env)[0]


def run(quick: bool) -> dict:
    repeats = 3 if quick else 9      # the host's noise comes in bursts of seconds: more, alternated runs
    cold_runs = 1 if quick else 2
    session_rel = str(TABLE2_SESSION.relative_to(ROOT))
    with tempfile.TemporaryDirectory(prefix="ccmma-bench-") as tmp:
        out = str(Path(tmp) / "x")
        calib = [sys.executable, "-m", "ccmma_cli", "calibrate", session_rel, "-o", out, "-q", "--force"]
        imports = [sys.executable, "-c", IMPORTS]
        ccmma_imports = [sys.executable, "-c", CCMMA_IMPORTS]
        calib_no_polish = calib + ["--no-polish"]   # no scipy.optimize import (and no LM, ~4 ms)
        env = dict(os.environ)
        env.pop("NUMBA_CACHE_DIR", None)
        probe = [sys.executable, "-c", CACHE_PROBE % str(TABLE2_SESSION)]
        floor_cli = [sys.executable, str(HERE / "stack_floor_cli.py"), "run", session_rel,
                     str(Path(tmp) / "floor.yaml")]
        phases_cmd = [sys.executable, "-m", "benchmarks.e2e_phases", session_rel, str(Path(tmp) / "phases")]
        compiled = compileall.compile_dir(str(ROOT / "ccmma_cli"), quiet=1, force=False)
        # warm-up: the cache is current, the files are in the page cache (quick: the cheaper probe,
        # which calls the same two kernels)
        _timed_run(probe if quick else calib, env)
        _timed_run(imports, env)
        _timed_run(floor_cli, env)       # its numba cache (benchmarks/__pycache__) is current after this
        if not quick:
            _timed_run(ccmma_imports, env)
        warm, imp, floor_s, own, one, phases, no_polish = [], [], [], [], [], [], []
        env1 = dict(env, NUMBA_NUM_THREADS="1")
        for _ in range(repeats):
            warm.append(_timed_run(calib, env))
            imp.append(_timed_run(imports, env))
            floor_s.append(_timed_run(floor_cli, env))
            if not quick:
                phases.append(_phases(phases_cmd, env))
                own.append(_timed_run(ccmma_imports, env))
                one.append(_timed_run(calib, env1))
                no_polish.append(_timed_run(calib_no_polish, env))
        cold = []
        for _ in range(cold_runs):
            with tempfile.TemporaryDirectory(prefix="ccmma-numba-cache-") as cache:
                cold.append(_timed_run(calib, dict(env, NUMBA_CACHE_DIR=cache)))
        r = subprocess.run(probe, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
        cache_probe = json.loads(r.stdout.strip().splitlines()[-1]) if r.returncode == 0 else {"error": r.stderr}
    session = read_session(TABLE2_SESSION)
    arm = load_arm(session.arm_name)
    cfg = load_optimizer(None)
    if not quick:
        calibrate(arm, session, cfg, seed=0)
    inproc = []
    cal = None
    for _ in range(0 if quick else repeats):   # full run only
        t0 = time.perf_counter()
        cal = calibrate(arm, session, cfg, seed=0)
        inproc.append(time.perf_counter() - t0)
    warm_m, imp_m, floor_m = float(np.median(warm)), float(np.median(imp)), float(np.median(floor_s))
    ratio = warm_m / imp_m
    ratio_floor = warm_m / floor_m
    added = warm_m - floor_m
    allowance = (WARM_RATIO_TARGET - 1.0) * imp_m
    compile_s = [c - warm_m for c in cold]
    res = {"command": " ".join(["python"] + calib[1:5] + ["-o", "TMP/x", "-q", "--force"]), "repeats": repeats,
           "warm_calibrate_s": spread(warm), "dependency_imports_s": spread(imp), "ccmma_imports_s": spread(own),
           "ratio_warm_over_imports": ratio,
           "ratio_same_pair": spread(w / i for w, i in zip(warm, imp, strict=True)),
           "stack_floor_cli_s": spread(floor_s),
           "stack_floor_command": " ".join(["python", "benchmarks/stack_floor_cli.py", "run", session_rel,
                                            "TMP/floor.yaml"]),
           "ratio_stack_floor_over_imports": floor_m / imp_m,
           "ratio_warm_over_stack_floor": ratio_floor,
           "ratio_warm_over_stack_floor_same_triple": spread(w / f for w, f in zip(warm, floor_s, strict=True)),
           "added_over_stack_floor_s": added, "allowance_s": allowance,
           "added_over_stack_floor_same_triple_s": spread(w - f for w, f in zip(warm, floor_s, strict=True)),
           "bytecode_compiled": bool(compiled),
           "warm_calibrate_no_polish_s": spread(no_polish),
           "added_over_stack_floor_no_polish_s": (float(np.median(no_polish)) - floor_m) if no_polish else None,
           "phases_s": {k: spread(p[k] for p in phases) for k in (phases[0] if phases else {})},
           "warm_calibrate_one_numba_thread_s": spread(one),
           "cold_calibrate_s": spread(cold), "cold_compile_s": spread(compile_s),
           "fresh_process_cache_load": cache_probe,
           "calibrate_in_process_s": spread(inproc),
           "calibrate_in_process_detail": None if cal is None else {
               "gsaa_nfev": int(cal.gsaa.nfev), "gsaa_generations": int(cal.gsaa.nit), "gsaa_wall_s": cal.gsaa.wall_s,
               "polish_wall_s": None if cal.polish is None else cal.polish.wall_s}}
    c = max(compile_s)
    res["targets"] = {
        "warm_vs_imports": target(f"calibrate warm <= {WARM_RATIO_TARGET:g}x the dependency imports, same run",
                                  ratio, ratio <= WARM_RATIO_TARGET, unit="x", warm_s=warm_m, imports_s=imp_m),
        "added_over_stack_floor": target(
            f"calibrate warm - a bare CLI on the same stack (stack_floor_cli.py) <= {WARM_RATIO_TARGET - 1:g}x "
            "the imports, same run", added, added <= allowance, unit="s", allowance_s=allowance, warm_s=warm_m,
            stack_floor_s=floor_m, imports_s=imp_m, proposed=True,
            why="the spec's baseline omits numba's per-process set-up, scipy.optimize (`import scipy` is lazy) "
                f"and typer's option coercion: the bare CLI alone is {floor_m / imp_m:.2f}x the imports in this "
                "run; this keeps the spec's allowance for ccmma's own work and puts it on top of that floor"),
        "cold_compile": target(f"cold compile (cold - warm) <= {COLD_TARGET_S:g} s", c,
                               c <= COLD_TARGET_S, unit="s"),
    }
    return res


def _phases(cmd: list[str], env: dict) -> dict:
    wall, stdout = _run(cmd, env)
    out = json.loads(stdout.strip().splitlines()[-1])
    out["interpreter_start_and_exit"] = wall - out["total_in_process"]
    out["process_wall"] = wall
    return out


def render(res: dict) -> str:
    cp = res["fresh_process_cache_load"]
    rows = [["ccmma calibrate, warm numba cache", mmm(res["warm_calibrate_s"])],
            ["import numpy, numba, scipy, h5py, typer, rich, yaml", mmm(res["dependency_imports_s"])],
            ["ratio warm / imports (medians)", f"{res['ratio_warm_over_imports']:.2f}x"],
            ["ratio warm / imports (same pair)", mmm(res["ratio_same_pair"])],
            ["stack floor: bare typer+h5py+numba+rich+yaml CLI", mmm(res["stack_floor_cli_s"])],
            ["ratio stack floor / imports (medians)", f"{res['ratio_stack_floor_over_imports']:.2f}x"],
            ["ratio warm / stack floor (medians)", f"{res['ratio_warm_over_stack_floor']:.2f}x"],
            ["ratio warm / stack floor (same run)", mmm(res["ratio_warm_over_stack_floor_same_triple"])],
            ["added: warm - stack floor (medians)", f"{res['added_over_stack_floor_s']:.3f}"],
            ["added: warm - stack floor (same run)", mmm(res["added_over_stack_floor_same_triple_s"])],
            ["allowance: (1.5 - 1) x imports", f"{res['allowance_s']:.3f}"],
            ["ccmma calibrate --no-polish, warm (no scipy.optimize)", mmm(res["warm_calibrate_no_polish_s"])],
            ["added without the polish: --no-polish - stack floor", res["added_over_stack_floor_no_polish_s"]],
            ["ccmma calibrate, warm, NUMBA_NUM_THREADS=1", mmm(res["warm_calibrate_one_numba_thread_s"])],
            ["import ccmma_cli.cli, .calibration, .result, ... (all)", mmm(res["ccmma_imports_s"])],
            ["fresh process: first evaluate (cache load)", f"{cp.get('first_evaluate_s', float('nan')):.3f}"],
            ["fresh process: first positions (cache load)", f"{cp.get('first_positions_s', float('nan')):.3f}"],
            ["calibrate() in this process (compute only)", mmm(res["calibrate_in_process_s"])],
            ["ccmma calibrate, cold (empty NUMBA_CACHE_DIR)", mmm(res["cold_calibrate_s"])],
            ["cold compile = cold - warm", mmm(res["cold_compile_s"])]]
    text = table(f"4. end to end ({res['repeats']} runs, seconds, median [min, max]): {res['command']}",
                 ["what", "seconds"], rows)
    if res.get("phases_s"):
        prow = [[k.replace("_", " "), mmm(v)] for k, v in res["phases_s"].items()]
        text += "\n" + table("   where a warm calibrate's time goes (benchmarks/e2e_phases.py, a fresh process "
                             "per run)", ["phase", "seconds"], prow)
    return text
