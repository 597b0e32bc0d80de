"""Section 1: kernel throughput at P = 200 individuals x N = 500 samples (the Table 2 session).

Objective.evaluate with the numba parallel kernel (all numba threads), the same kernel on one
thread, and the vectorized numpy evaluators of numpy_objective.py. The configurations are timed
in interleaved rounds (one timing of each per round), so that a burst of load from elsewhere hits
all of them alike and the ratios of one round stay meaningful; figures are medians over rounds
with min and max. Also: the cost of one parallel launch, in this process and, in subprocesses,
under each available threading layer.
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys

import numba
import numpy as np

from benchmarks.common import ROOT, TABLE2_SESSION, calls_for, mmm, random_population, spread, table, target, time_calls
from benchmarks.launch_probe import tiny_objective
from benchmarks.numpy_objective import NumpyObjective
from ccmma_cli.arm import load_arm
from ccmma_cli.objective import Objective
from ccmma_cli.session import read_session, read_truth
from ccmma_cli.settings import load_optimizer

P, N = 200, 500
NS_TARGET = 6.0
SPEEDUP_TARGET = 40.0
AGREEMENT_RTOL = 1e-9
ALL_CORES_FRACTION = 0.8   # a round whose parallel speed-up over one thread is below 0.8x the thread
                           # count did not get a core per thread (1.6 on two threads)


def _agreement(objective: Objective, npobj: NumpyObjective, pop: np.ndarray) -> dict:
    ref = objective.evaluate(pop)
    out = {}
    for name in npobj.evaluators:
        got = npobj.evaluator(name)(pop)
        rel = float(np.max(np.abs(got - ref) / np.abs(ref)))
        out[name] = {"max_relative_difference": rel, "rtol": AGREEMENT_RTOL, "agrees": rel <= AGREEMENT_RTOL}
    out["individuals"] = int(pop.shape[0])
    out["note"] = "population = the true errors, the nominal arm and 198 uniform draws in the default bounds"
    return out


def _probe_layer(layer: str, repeats: int, **extra_env: str) -> dict:
    env = dict(os.environ, NUMBA_THREADING_LAYER=layer, **extra_env)
    try:
        r = subprocess.run([sys.executable, "-m", "benchmarks.launch_probe", str(repeats)], cwd=ROOT, env=env,
                           capture_output=True, text=True, timeout=300)
    except subprocess.TimeoutExpired:
        return {"available": False, "error": "timed out"}
    if r.returncode != 0:
        return {"available": False, "error": r.stderr.strip().splitlines()[-1:] or ["failed"]}
    res = json.loads(r.stdout.strip().splitlines()[-1])
    res["available"] = True
    t = res["threads"]
    if t > 1:
        res["launch_overhead_s"] = res[f"tiny_{t}_threads_s"]["median"] - res["tiny_1_threads_s"]["median"]
    return res


def run(quick: bool) -> dict:
    session = read_session(TABLE2_SESSION)
    arm = load_arm(session.arm_name)
    truth = read_truth(TABLE2_SESSION)
    objective = Objective.from_session(arm, session)
    assert objective.n_samples == N
    half = load_optimizer(None).bounds.half_widths(arm.n_joints)
    pop = random_population(np.random.default_rng(0), half, P)
    pop[0] = truth.errors.ravel()
    pop[1] = 0.0
    npobj = NumpyObjective(objective)
    agreement = _agreement(objective, npobj, pop)

    threads = numba.config.NUMBA_NUM_THREADS
    # many short rounds: the host of this VM withdraws the second vCPU for seconds at a time (the
    # parallel kernel then runs at its one-thread speed), and 40 rounds spread over ~6 s sample
    # those periods in proportion instead of landing all in one
    rounds = 12 if quick else 40
    configs = {f"numba_parallel_{threads}_threads": [threads, lambda: objective.evaluate(pop), 1],
               "numba_1_thread": [1, lambda: objective.evaluate(pop), 1]}
    for name in npobj.evaluators:
        f = npobj.evaluator(name)
        configs[f"numpy_{name}"] = [1, (lambda f=f: f(pop)), 1]
    for cfg in configs.values():   # warm-up (load the cache, allocate scratch) and calls per timing
        numba.set_num_threads(cfg[0])
        cfg[2] = calls_for(cfg[1], 0.01)
    times = {k: [] for k in configs}
    for _ in range(rounds):
        for k, (t, fn, inner) in configs.items():
            numba.set_num_threads(t)
            times[k].append(time_calls(fn, 1, inner=inner, warmup=0)["median"])
    numba.set_num_threads(threads)

    par = f"numba_parallel_{threads}_threads"
    res: dict = {"P": P, "N": N, "rounds": rounds, "numba_threads": threads,
                 "threading_layer": numba.threading_layer(), "agreement_with_objective_evaluate": agreement,
                 "configs": {}}
    for k, ts in times.items():
        ts = np.asarray(ts)
        res["configs"][k] = {"seconds_per_evaluation_of_population": spread(ts),
                             "ns_per_position": spread(ts / (P * N) * 1e9),
                             "positions_per_s": spread(P * N / ts),
                             "objective_evaluations_per_s": spread(P / ts)}
    speedups = {}
    for k in times:
        if k.startswith("numpy_"):
            speedups[f"{par}_vs_{k}"] = spread(np.asarray(times[k]) / np.asarray(times[par]))
    speedups[f"{par}_vs_numba_1_thread"] = spread(np.asarray(times["numba_1_thread"]) / np.asarray(times[par]))
    res["speedups_same_round"] = speedups
    # cores the machine delivered in each round: the one-thread time over the parallel time of the
    # same round (about 2 with two cores, about 1 when the host runs the VM on one)
    delivered = np.asarray(times["numba_1_thread"]) / np.asarray(times[par])
    threshold = ALL_CORES_FRACTION * threads
    full = delivered >= threshold
    res["cores_delivered"] = None if threads == 1 else {
        "per_round": spread(delivered), "all_cores_threshold": threshold,
        "rounds_with_all_cores": int(full.sum()), "rounds": rounds,
        "ns_per_position_in_all_core_rounds": spread(np.asarray(times[par])[full] / (P * N) * 1e9),
        "ns_per_position_in_other_rounds": spread(np.asarray(times[par])[~full] / (P * N) * 1e9)}

    # one parallel launch: a 20-sample, 2-individual objective, all threads vs one
    tiny = tiny_objective(arm, session)
    pop2 = pop[:2].copy()
    launch = {}
    for t in sorted({1, threads}):
        numba.set_num_threads(t)
        inner = calls_for(lambda: tiny.evaluate(pop2), 0.005, cap=500)
        launch[f"{t}_threads_s"] = time_calls(lambda: tiny.evaluate(pop2), 5 if quick else 9, inner=inner, warmup=0)
    numba.set_num_threads(threads)
    launch["launch_overhead_s"] = launch[f"{threads}_threads_s"]["median"] - launch["1_threads_s"]["median"]
    res["launch_this_process"] = launch
    layers = {}
    candidates = [("omp", "omp", {}), ("omp, OMP_WAIT_POLICY=passive", "omp", {"OMP_WAIT_POLICY": "passive"}),
                  ("workqueue", "workqueue", {})]
    if importlib.util.find_spec("tbb"):
        candidates.append(("tbb", "tbb", {}))
    if quick:   # this process measured omp already
        candidates = candidates[1:]
    for label, layer, extra in candidates:
        layers[label] = _probe_layer(layer, 3 if quick else 7, **extra)
        layers[label]["env"] = {"NUMBA_THREADING_LAYER": layer, **extra}
    res["threading_layers"] = layers

    ns = res["configs"][par]["ns_per_position"]["median"]
    sp = speedups[f"{par}_vs_numpy_matmul"]["median"]
    fastest_np = min((k for k in times if k.startswith("numpy_")), key=lambda k: np.median(times[k]))
    sp_fast = speedups[f"{par}_vs_{fastest_np}"]["median"]
    agree = all(agreement[n]["agrees"] for n in npobj.evaluators)
    res["targets"] = {
        "kernel_ns_per_position": target(f"<= {NS_TARGET:g} ns/position, {threads} threads, P=200 x N=500",
                                         ns, ns <= NS_TARGET, unit="ns",
                                         rounds_with_all_cores=None if threads == 1 else f"{int(full.sum())}/{rounds}"),
        "kernel_vs_numpy": target(f">= {SPEEDUP_TARGET:g}x numpy_matmul, same rounds", sp, sp >= SPEEDUP_TARGET,
                                  unit="x",
                                  against_fastest_numpy={"evaluator": fastest_np, "speedup": sp_fast,
                                                         "met": sp_fast >= SPEEDUP_TARGET}),
        "numpy_reference_agrees": target(f"numpy evaluators = Objective.evaluate to {AGREEMENT_RTOL:g} rel",
                                         max(agreement[n]["max_relative_difference"] for n in npobj.evaluators),
                                         agree),
    }
    return res


def render(res: dict) -> str:
    rows = []
    for k, v in res["configs"].items():
        rows.append([k, mmm(v["seconds_per_evaluation_of_population"], 1e3), mmm(v["ns_per_position"]),
                     f"{v['positions_per_s']['median']:.3g}", f"{v['objective_evaluations_per_s']['median']:.3g}"])
    out = [table(f"1. kernel throughput, P={res['P']} x N={res['N']} ({res['rounds']} rounds; median [min, max]; "
                 f"layer {res['threading_layer']})",
                 ["evaluator", "ms / population", "ns / position", "positions/s", "evaluations/s"], rows)]
    rows = [[k, mmm(v)] for k, v in res["speedups_same_round"].items()]
    ag = res["agreement_with_objective_evaluate"]
    rows += [[f"numpy_{n} vs Objective.evaluate, max rel diff", f"{ag[n]['max_relative_difference']:.2e}"]
             for n in ("matmul", "vector", "batched")]
    cd = res["cores_delivered"]
    if cd is not None:
        rows += [["cores delivered per round (1-thread time / parallel time)", mmm(cd["per_round"])],
                 [f"rounds with a core per thread (speed-up >= {cd['all_cores_threshold']:g})",
                  f"{cd['rounds_with_all_cores']}/{cd['rounds']}"],
                 ["ns / position, parallel, in those rounds", mmm(cd["ns_per_position_in_all_core_rounds"])],
                 ["ns / position, parallel, in the other rounds", mmm(cd["ns_per_position_in_other_rounds"])]]
    out.append(table("   speedups (same round) and agreement", ["ratio", "value"], rows))
    rows = []
    lp = res["launch_this_process"]
    rows.append([f"this process ({res['threading_layer']})", lp["1_threads_s"]["median"] * 1e6,
                 lp[f"{res['numba_threads']}_threads_s"]["median"] * 1e6, lp["launch_overhead_s"] * 1e6, "-", "-"])
    for layer, v in res["threading_layers"].items():
        if not v.get("available"):
            rows.append([f"subprocess {layer}", "unavailable", "-", "-", "-", "-"])
            continue
        t = v["threads"]
        rows.append([f"subprocess {layer}", v["tiny_1_threads_s"]["median"] * 1e6,
                     v[f"tiny_{t}_threads_s"]["median"] * 1e6, v.get("launch_overhead_s", 0.0) * 1e6,
                     v["P200_N500_1_threads_s"]["median"] * 1e3, v[f"P200_N500_{t}_threads_s"]["median"] * 1e3])
    out.append(table("   parallel launch (20 samples x 2 individuals) and P=200 x N=500 per threading layer",
                     ["where", "tiny 1 thr us", "tiny all thr us", "launch us", "P200 1 thr ms", "P200 all ms"],
                     rows))
    return "\n".join(out)
