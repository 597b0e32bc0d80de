"""Section 5: scale. `ccmma calibrate` of simulated sessions of N = 10^3 .. 10^6 samples.

Sessions: `ccmma simulate --arm ccmma-4dof --errors paper --seed 21 --placement 700,-450,0,90
--poses-per-hole N/10` (10 holes, one placement), made once into benchmarks/.scale-cache (the
1,000,000-sample one is timed: the simulate target). For every N and for NUMBA_NUM_THREADS = 1
and 2 (alternating): `python -m ccmma_cli calibrate SESSION -o TMP/c -q --force` in a subprocess, wall time
(median of the repeats) and peak RSS of that process (os.wait4's ru_maxrss: the base process
included). At the largest N five pairs instead of three, each with `cores_free()` measured
just before and after it (the VM here withholds the second core for minutes at a time). Per
phase: benchmarks/scale_probe.py once per N on two threads. At the largest N:
`verify`, `measure` (CSV of every sample) and `report` of that calibration, timed the same way.
--quick: N up to 100,000 and one repeat; the targets at 10^6 are then reported as not measured.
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

from benchmarks.common import HERE, ROOT, spread, table, target

CACHE = HERE / ".scale-cache"
FULL_N = (1_000, 10_000, 100_000, 200_000, 1_000_000)
QUICK_N = (1_000, 10_000, 100_000)
SIM_ARGS = ["--arm", "ccmma-4dof", "--errors", "paper", "--seed", "21", "--placement", "700,-450,0,90"]


def _run(args, threads: int | None = None, program=("-m", "ccmma_cli")) -> tuple[float, int, int]:
    """(wall s, peak RSS KiB, exit code) of `python PROGRAM ARGS` (default `-m ccmma_cli`) in a
    subprocess."""
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    if threads is not None:
        env["NUMBA_NUM_THREADS"] = str(threads)
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, *map(str, program), *map(str, args)], cwd=ROOT, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    err = proc.stderr.read().decode(errors="replace") if proc.stderr else ""
    proc.stderr.close()
    if proc.returncode not in (0, 1):
        raise RuntimeError(f"ccmma {' '.join(map(str, args))} failed ({proc.returncode}): {err[-2000:]}")
    return wall, int(usage.ru_maxrss), proc.returncode


_BURN = ("import time\nt = time.perf_counter()\ns = 0\nfor i in range(4_000_000):\n    s += i\n"
         "print(time.perf_counter() - t)")


def cores_free() -> float:
    """How many of the two cores CPU-bound work gets now: 2 x the time of one pure-Python loop
    alone over the mean time of two run at once (2.0: both cores free; 1.0: the VM gives one).
    Taken around each 1-and-2-thread pair at the largest N, so that a pair run while the VM
    withheld the second core can be told from the code's own speed-up."""
    def burn(k: int) -> list[float]:
        procs = [subprocess.Popen([sys.executable, "-c", _BURN], stdout=subprocess.PIPE, text=True) for _ in range(k)]
        return [float(p.communicate()[0]) for p in procs]
    alone = burn(1)[0]
    both = burn(2)
    return 2.0 * alone / (sum(both) / 2.0)


def _session(N: int) -> tuple[Path, float | None]:
    CACHE.mkdir(exist_ok=True)
    path = CACHE / f"scale-{N}.h5"
    if path.exists():
        return path, None
    wall, _, _ = _run(["simulate", *SIM_ARGS, "--poses-per-hole", N // 10, "-o", path, "-q", "--force"])
    return path, wall


def run(quick: bool) -> dict:
    Ns = QUICK_N if quick else FULL_N
    repeats = 1 if quick else 3
    out: dict = {"N": list(Ns), "calibrate": {}, "phases": {}, "simulate_s": {}, "tools": {}}
    # a fresh simulate of the largest session (timed), the others from the cache when present
    big = Ns[-1]
    stale = CACHE / f"scale-{big}.h5"
    if stale.exists() and not quick:
        stale.unlink()
    for N in Ns:
        path, sim = _session(N)
        if sim is not None:
            out["simulate_s"][str(N)] = sim
    tmp = Path(tempfile.mkdtemp(prefix="ccmma-scale-"))
    # byte-compiled as a wheel's install does: with PYTHONDONTWRITEBYTECODE (set on the benchmark
    # machine) an editable install would compile a changed module from source in every run, at
    # one and two threads alike (end_to_end.py does the same)
    out["byte_compiled"] = bool(compileall.compile_dir(str(ROOT / "ccmma_cli"), quiet=1, force=False))
    for N in Ns:
        path = CACHE / f"scale-{N}.h5"
        _run(["calibrate", path, "-o", tmp / "warm", "-q", "--force"])          # warm-up (numba cache)
        # one and two threads alternate, so that the VM's drift (10-40 % over minutes here) falls on
        # both alike; the speed-up is also given per back-to-back pair
        walls, rss = {1: [], 2: []}, {1: [], 2: []}
        last = N == Ns[-1]
        cores = []
        # the two-thread target is read at the largest N: more pairs there, each with the cores the
        # VM gave just before and just after it
        for _ in range(repeats + 2 if last and not quick else repeats):
            before = cores_free() if last else None
            for threads in (1, 2):
                w, r, _ = _run(["calibrate", path, "-o", tmp / f"c{N}", "-q", "--force"], threads)
                walls[threads].append(w)
                rss[threads].append(r)
            if last:
                cores.append((before, cores_free()))
        row = {str(t): {"wall_s": spread(walls[t]), "peak_rss_kib": max(rss[t]), "load_1min": os.getloadavg()[0]}
               for t in (1, 2)}
        row["speedup_per_pair"] = spread(a / b for a, b in zip(walls[1], walls[2], strict=True))
        if last:
            row["pairs"] = [{"wall_1_s": a, "wall_2_s": b, "speedup": a / b, "cores_free_before": c0,
                             "cores_free_after": c1} for a, b, (c0, c1) in zip(walls[1], walls[2], cores, strict=True)]
            # what no thread count changes: the same stack's bare CLI on this session (interpreter,
            # imports, numba's set-up, reading the readings; benchmarks/stack_floor_cli.py)
            floor = {1: [], 2: []}
            for _ in range(repeats):
                for threads in (1, 2):
                    floor[threads].append(_run(["run", path, tmp / "floor.yaml"], threads,
                                               program=[HERE / "stack_floor_cli.py"])[0])
            row["stack_floor_s"] = {str(t): spread(floor[t]) for t in (1, 2)}
        out["calibrate"][str(N)] = row
        env = dict(os.environ, OPENBLAS_NUM_THREADS="1", NUMBA_NUM_THREADS="2")
        probe = subprocess.run([sys.executable, "-m", "benchmarks.scale_probe", str(path)], cwd=ROOT, env=env,
                               capture_output=True, text=True, check=True)
        out["phases"][str(N)] = json.loads(probe.stdout.strip().splitlines()[-1])
    cal = tmp / f"c{big}"
    path = CACHE / f"scale-{big}.h5"
    for name, args in (("verify", ["verify", f"{cal}.yaml", path, "-q"]),
                       ("measure", ["measure", f"{cal}.yaml", path, "-o", tmp / "points.csv", "-q", "--force"]),
                       ("report", ["report", f"{cal}.h5", "-o", tmp / "report", "-q", "--force"])):
        walls = []
        for _ in range(repeats):
            w, r, _ = _run(args, 2)
            walls.append(w)
        out["tools"][name] = {"wall_s": spread(walls), "peak_rss_kib": r, "N": big}
    out["targets"] = _targets(out, quick)
    out["load_at_end"] = list(os.getloadavg())
    return out


def _targets(out: dict, quick: bool) -> dict:
    cal = out["calibrate"]

    def wall(N, threads=2):
        r = cal.get(str(N))
        return None if r is None else r[str(threads)]["wall_s"]["median"]

    def rss(N):
        r = cal.get(str(N))
        return None if r is None else r["2"]["peak_rss_kib"] / 1024.0

    t = {}
    M = 1_000_000

    def add(key, text, value, ok, unit):
        t[key] = target(text, value if value is not None else "not measured (quick run)",
                        bool(value is not None and ok), unit=unit)

    w6, w5, w2 = wall(M), wall(100_000), wall(200_000)
    add("calibrate_1e6_wall", "calibrate of 1,000,000 samples <= 15 s (2 threads)", w6,
        w6 is not None and w6 <= 15, "s")
    add("calibrate_1e6_rss", "peak RSS of that calibrate <= 600 MB", rss(M), rss(M) is not None and rss(M) <= 600,
        "MiB")
    add("calibrate_2e5_wall", "calibrate of 200,000 samples <= 4 s", w2, w2 is not None and w2 <= 4, "s")
    lin = None if w6 is None or w5 is None else (w6 / M) / (w5 / 100_000)
    add("linear_wall", "wall per sample at 10^6 <= 1.2x that at 10^5", lin, lin is not None and lin <= 1.2, "x")
    growth = None if rss(M) is None else (rss(M) - rss(100_000)) * 1024.0 / (M - 100_000)
    add("rss_growth", "peak RSS grows <= 0.4 kB per sample (10^5 -> 10^6)", growth,
        growth is not None and growth * 1.024 <= 0.4, "KiB/sample")
    w61 = wall(M, 1)
    sp = None if w6 is None or w61 is None else w61 / w6
    add("two_threads", "two threads >= 1.6x faster than one at 10^6 (ratio of the median walls)", sp,
        sp is not None and sp >= 1.6, "x")
    if str(M) in cal:
        t["two_threads"]["per_pair"] = cal[str(M)]["speedup_per_pair"]
        # not the target (that is the medians of every pair): the pairs the VM gave both cores for
        quiet = [p["speedup"] for p in cal[str(M)].get("pairs", ())
                 if min(p["cores_free_before"], p["cores_free_after"]) >= 1.8]
        t["two_threads"]["pairs_with_both_cores_free"] = spread(quiet)
        f = cal[str(M)].get("stack_floor_s")
        own = None if f is None else (w61 - f["1"]["median"]) / (w6 - f["2"]["median"])
        add("two_threads_over_stack_floor", "proposed: two threads >= 1.6x faster than one at 10^6 on what ccmma "
            "adds to the stack floor (calibrate wall - the bare CLI on the same stack, per thread count)", own,
            own is not None and own >= 1.6, "x")
        t["two_threads_over_stack_floor"]["proposed"] = True
        t["two_threads_over_stack_floor"]["why"] = (
            "the bare CLI on the same stack (interpreter, numba's set-up with scipy.linalg, scipy.optimize, h5py "
            "reading the session) costs the same on any thread count and bounds the end-to-end ratio whatever "
            "the kernels do")
        if f is not None:
            t["two_threads_over_stack_floor"]["stack_floor_share_of_two_thread_wall"] = f["2"]["median"] / w6
    sim = out["simulate_s"].get(str(M))
    add("simulate_1e6", "simulate of 10^6 samples <= 20 s", sim, sim is not None and sim <= 20, "s")
    for name in ("verify", "measure", "report"):
        r = out["tools"].get(name)
        v = None if r is None or r["N"] != M else r["wall_s"]["median"]
        add(f"{name}_1e6", f"{name} at 10^6 <= 3 s", v, v is not None and v <= 3, "s")
    return t


def render(res: dict) -> str:
    rows = []
    for N in res["N"]:
        c = res["calibrate"][str(N)]
        ph = res["phases"].get(str(N), {})
        rows.append([N, c["1"]["wall_s"]["median"], c["2"]["wall_s"]["median"],
                     c["2"]["wall_s"]["median"] / N * 1e6, c["2"]["peak_rss_kib"] / 1024.0,
                     ph.get("rank_analysis"), ph.get("gsaa"), ph.get("polish"), ph.get("uncertainty"),
                     ph.get("objective_build"), ph.get("stats"), ph.get("read_session")])
    out = [table("scale: calibrate of simulated sessions (4-axis arm, 10 holes, 1 placement)",
                 ["N", "1 thr s", "2 thr s", "us/sample", "RSS MiB", "rank", "gsaa", "polish", "unc",
                  "build", "stats", "read"], rows)]
    tools = [[k, v["N"], v["wall_s"]["median"], v["peak_rss_kib"] / 1024.0] for k, v in res["tools"].items()]
    sims = [[f"simulate {k}", int(k), v, None] for k, v in res["simulate_s"].items()]
    out.append(table("scale: the other commands at the largest N", ["command", "N", "wall s", "RSS MiB"],
                     sims + tools))
    return "\n".join(out)
