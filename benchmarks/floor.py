"""Section 3: time to the noise floor.

The floor is F* = the objective of the true errors; a run has reached it when its best objective
is <= 1.01 F*. Two settings:

- default: sample_sessions/paper-table2.h5 with configs/gsaa.yaml (theta half width 0.01 rad);
- wide: a session simulated with the Table 2 errors plus zero offsets (0, 0.2, -0.3, 0.25) rad on
  joints 1-4 (Placement(700, -450, 0, 90), 50 poses per hole, seed 21), searched with
  configs/gsaa-wide.yaml (theta half width 0.5 rad).

Both search the identified set of the rank analysis at the nominal arm, inside the config's box,
through Objective.evaluate (the same numba kernel for every solver). Solvers, per seed:

- gsaa: ccmma's Gsaa with the config's settings and its own stopping rule, stopped early at the
  target (or the evaluation budget): it counts as reached only if it gets there before its rule stops it;
- gsaa+polish: what `ccmma calibrate` runs: Gsaa with the default stopping rule, then
  ccmma_cli.polish.polish (LM); evaluations = GSAA's + LM's residual evaluations + 2 n_free per
  Jacobian;
- de: scipy differential_evolution, vectorized, P = 60 (init = P uniform draws in
  the box from the seed's generator, row 0 the nominal arm, as Gsaa does), polish off, tol 0,
  stopped by a callback at the target or by the same evaluation budget;
- dual_annealing: scipy, one individual per call (numba on one thread for it: a parallel launch
  for one individual only adds a wake-up), started at the nominal arm, maxfun capped, stopped by
  a callback at the target; local search on (the default);
- least_squares: scipy, method 'lm', from the nominal arm on the residuals (deterministic: one
  result, its wall time a median of repeats).

Wall times are medians of repeats of the same seed (the runs are deterministic), GSAA, DE and
GSAA + polish interleaved round by round; a run that missed the target is not repeated.
Evaluations are counted by wrapping the objective (GSAA's and DE's own counts agree).
"""

from __future__ import annotations

import dataclasses
import time

import numba
import numpy as np
from scipy.optimize import differential_evolution, dual_annealing, least_squares

from benchmarks.common import TABLE2_SESSION, mmm, repo_path, spread, table, target
from ccmma_cli import identify
from ccmma_cli.arm import PAPER_TABLE2, load_arm
from ccmma_cli.gsaa import Gsaa, first_population
from ccmma_cli.objective import Objective
from ccmma_cli.polish import polish
from ccmma_cli.session import read_session, read_truth
from ccmma_cli.settings import load_optimizer
from ccmma_cli.simulate import Placement, simulate_session

FLOOR_FACTOR = 1.01
DE_POPULATION = 60   # scipy DE's population (GSAA's own grows with the dimension: gsaa.first_population)
THETA_OFFSETS = (0.0, 0.2, -0.3, 0.25)
SOLVERS = ("gsaa", "gsaa+polish", "de", "dual_annealing", "least_squares")


@dataclasses.dataclass
class Problem:
    name: str
    objective: Objective
    config: object
    free: np.ndarray
    half: np.ndarray
    F_star: float
    target: float
    F_nominal: float
    identified: tuple
    truth_in_box: list

    def population(self, x: np.ndarray) -> np.ndarray:
        """(S, n_free) -> (S,) through Objective.evaluate."""
        pop = np.zeros((x.shape[0], self.objective.n_params))
        pop[:, self.free] = x
        return self.objective.evaluate(pop)

    def residuals(self, x: np.ndarray) -> np.ndarray:
        e = np.zeros((1, self.objective.n_params))
        e[0, self.free] = x
        return self.objective.residuals(e)[0]


def make_problem(name: str) -> Problem:
    arm = load_arm("ccmma-4dof")
    if name == "default":
        session, truth = read_session(TABLE2_SESSION), read_truth(TABLE2_SESSION)
        config = load_optimizer(None)
        errors = truth.errors
    else:
        errors = PAPER_TABLE2.copy()
        errors[:, 4] += THETA_OFFSETS
        session, truth = simulate_session(arm, errors, [Placement(700, -450, 0, 90)], poses_per_hole=50, seed=21)
        config = load_optimizer("gsaa-wide")
    objective = Objective.from_session(arm, session)
    n = objective.n_params
    ident = identify.analyse(objective, np.zeros(n), config.tolerance)
    free = ident.free_index
    half = config.bounds.half_widths(arm.n_joints)[free]
    F_star = float(objective.evaluate(np.asarray(errors).ravel()[None, :])[0])
    F0 = float(objective.evaluate(np.zeros((1, n)))[0])
    true_free = np.asarray(errors).ravel()[free]
    return Problem(name=name, objective=objective, config=config, free=free, half=half, F_star=F_star,
                   target=FLOOR_FACTOR * F_star, F_nominal=F0, identified=ident.identified,
                   truth_in_box=[float(v) for v in true_free / half])


class Counter:
    """Counts individuals evaluated; `first_hit` is the count at which the target was first met."""

    def __init__(self, problem: Problem):
        self.problem = problem
        self.n = 0
        self.best = np.inf
        self.first_hit = None

    def record(self, F: np.ndarray) -> None:
        F = np.atleast_1d(F)
        if self.first_hit is None:
            hit = np.flatnonzero(F <= self.problem.target)
            if hit.size:
                self.first_hit = self.n + int(hit[0]) + 1
        self.n += F.size
        self.best = min(self.best, float(F.min()))


def run_gsaa(p: Problem, seed: int, budget: int) -> dict:
    """Gsaa with the config's settings and its own stopping rule, stopped early at the target."""
    t0 = time.perf_counter()
    solver = Gsaa(p.population, -p.half, p.half, p.config.gsaa, np.random.default_rng(seed), x0=np.zeros(p.free.size))
    res = solver.solve(target=p.target, callback=lambda s: s.nfev >= budget)
    wall = time.perf_counter() - t0
    return {"reached": bool(res.fun <= p.target), "evaluations": int(res.nfev), "wall_s": wall,
            "generations": int(res.nit), "best_over_floor": res.fun / p.F_star, "runs": len(res.runs) + 1,
            "message": res.message}


def run_gsaa_polish(p: Problem, seed: int) -> dict:
    t0 = time.perf_counter()
    solver = Gsaa(p.population, -p.half, p.half, p.config.gsaa, np.random.default_rng(seed), x0=np.zeros(p.free.size))
    g = solver.solve()
    x = np.zeros(p.objective.n_params)
    x[p.free] = g.x
    pol = polish(p.objective, x, p.free, p.config.polish)
    wall = time.perf_counter() - t0
    best = min(g.fun, pol.fun)
    evals = int(g.nfev + pol.nfev + 2 * p.free.size * pol.njev + 1)
    return {"reached": bool(best <= p.target), "evaluations": evals, "wall_s": wall,
            "gsaa_evaluations": int(g.nfev), "gsaa_generations": int(g.nit), "gsaa_over_floor": g.fun / p.F_star,
            "lm_nfev": int(pol.nfev), "lm_njev": int(pol.njev), "best_over_floor": best / p.F_star,
            "gsaa_wall_s": g.wall_s, "lm_wall_s": pol.wall_s}


def run_de(p: Problem, seed: int, budget: int) -> dict:
    P = DE_POPULATION
    cnt = Counter(p)

    def func(x):                      # vectorized: x (n, S)
        F = p.population(np.ascontiguousarray(x.T))
        cnt.record(F)
        return F

    def callback(intermediate_result):
        return bool(intermediate_result.fun <= p.target)

    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    init = rng.uniform(-p.half, p.half, size=(P, p.free.size))
    init[0] = 0.0
    res = differential_evolution(func, list(zip(-p.half, p.half, strict=True)), init=init, vectorized=True,
                                 updating="deferred", polish=False, tol=0.0, atol=0.0, maxiter=budget // P,
                                 callback=callback, rng=rng)
    wall = time.perf_counter() - t0
    return {"reached": bool(res.fun <= p.target), "evaluations": cnt.n, "wall_s": wall,
            "generations": int(res.nit), "best_over_floor": float(res.fun) / p.F_star,
            "first_hit_evaluation": cnt.first_hit}


def run_dual_annealing(p: Problem, seed: int, maxfun: int) -> dict:
    cnt = Counter(p)

    def func(x):
        F = float(p.population(x[None, :])[0])
        cnt.record(np.array([F]))
        return F

    def callback(x, f, context):
        return bool(f <= p.target)

    threads = numba.get_num_threads()
    numba.set_num_threads(1)   # one individual per call: a parallel launch cannot help, only wait
    try:
        t0 = time.perf_counter()
        res = dual_annealing(func, list(zip(-p.half, p.half, strict=True)), maxfun=maxfun, callback=callback,
                             rng=np.random.default_rng(seed), x0=np.zeros(p.free.size))
        wall = time.perf_counter() - t0
    finally:
        numba.set_num_threads(threads)
    return {"reached": bool(res.fun <= p.target), "evaluations": cnt.n, "wall_s": wall,
            "best_over_floor": float(res.fun) / p.F_star, "first_hit_evaluation": cnt.first_hit,
            "message": str(res.message[0] if isinstance(res.message, list | tuple) else res.message)}


def run_least_squares(p: Problem) -> dict:
    cnt = [0]

    def fun(x):
        cnt[0] += 1
        return p.residuals(x)

    t0 = time.perf_counter()
    res = least_squares(fun, np.zeros(p.free.size), method="lm")
    wall = time.perf_counter() - t0
    F = float(p.population(res.x[None, :])[0])
    return {"reached": bool(F <= p.target), "evaluations": cnt[0], "wall_s": wall, "best_over_floor": F / p.F_star,
            "nfev_scipy": int(res.nfev), "message": str(res.message)}


def _interleaved(fns: dict, repeats: int) -> dict:
    """Run deterministic solvers (name -> fn) once each, then `repeats - 1` more rounds, one run of
    each per round (so a burst of load from elsewhere hits them alike), repeating only those that
    reached the target: a run that did not reach it loses whatever its time. Each result gets
    wall_s = the median over its runs, and their spread."""
    first = {k: fn() for k, fn in fns.items()}
    walls = {k: [r["wall_s"]] for k, r in first.items()}
    same = dict.fromkeys(fns, True)
    again = [k for k, r in first.items() if r["reached"]]
    for _ in range(repeats - 1):
        for k in again:
            r = fns[k]()
            walls[k].append(r["wall_s"])
            same[k] = same[k] and r["evaluations"] == first[k]["evaluations"]
    out = {}
    for k, r in first.items():
        r = dict(r)
        r["wall_s"] = float(np.median(walls[k]))
        r["wall_s_runs"] = spread(walls[k])
        r["deterministic"] = same[k]
        out[k] = r
    return out


def _summary(runs: list[dict]) -> dict:
    return {"seeds": len(runs), "reached": int(sum(r["reached"] for r in runs)),
            "evaluations": spread(r["evaluations"] for r in runs), "wall_s": spread(r["wall_s"] for r in runs),
            "evaluations_reached": spread(r["evaluations"] for r in runs if r["reached"]),
            "wall_s_reached": spread(r["wall_s"] for r in runs if r["reached"]),
            "best_over_floor": spread(r["best_over_floor"] for r in runs)}


def run_setting(name: str, seeds: int, repeats: int, budget: int, da_maxfun: int) -> dict:
    t0 = time.perf_counter()
    p = make_problem(name)
    p.population(np.zeros((2, p.free.size)))   # warm the kernel
    setup = time.perf_counter() - t0
    per_seed = {s: [] for s in SOLVERS}
    for seed in range(seeds):
        runs = _interleaved({"gsaa": lambda seed=seed: run_gsaa(p, seed, budget),
                             "de": lambda seed=seed: run_de(p, seed, budget),
                             "gsaa+polish": lambda seed=seed: run_gsaa_polish(p, seed)}, repeats)
        runs.update(_interleaved({"dual_annealing": lambda seed=seed: run_dual_annealing(p, seed, da_maxfun)}, 1))
        for k, r in runs.items():
            per_seed[k].append(r)
    per_seed["least_squares"] = [_interleaved({"ls": lambda: run_least_squares(p)}, repeats)["ls"]]
    wins = []
    for g, d in zip(per_seed["gsaa"], per_seed["de"], strict=True):
        fewer = g["reached"] and (not d["reached"] or g["evaluations"] < d["evaluations"])
        faster = g["reached"] and (not d["reached"] or g["wall_s"] < d["wall_s"])
        wins.append({"fewer_evaluations": bool(fewer), "less_wall_time": bool(faster),
                     "evaluations_ratio_de_over_gsaa": d["evaluations"] / g["evaluations"],
                     "wall_ratio_de_over_gsaa": d["wall_s"] / g["wall_s"]})
    return {"setting": name, "config": repo_path(p.config.source), "identified": list(p.identified),
            "n_free": int(p.free.size), "population": first_population(p.config.gsaa, int(p.free.size)),
            "half_widths": [float(v) for v in p.half], "truth_over_half_width": p.truth_in_box,
            "F_star": p.F_star, "target": p.target, "F_nominal": p.F_nominal, "seeds": seeds,
            "wall_repeats": repeats, "evaluation_budget": budget, "dual_annealing_maxfun": da_maxfun,
            "setup_s": setup, "summary": {s: _summary(per_seed[s]) for s in SOLVERS},
            "gsaa_vs_de": wins, "runs": per_seed}


def run(quick: bool) -> dict:
    seeds = 3 if quick else 10
    repeats = 1 if quick else 3
    budget = 20_000 if quick else 200_000
    da_maxfun = 20_000 if quick else 100_000
    res = {"floor_factor": FLOOR_FACTOR, "settings": {}}
    for name in ("default", "wide"):
        res["settings"][name] = run_setting(name, seeds, repeats, budget, da_maxfun)
    targets = {}
    for name, s in res["settings"].items():
        w = s["gsaa_vs_de"]
        n_e = sum(x["fewer_evaluations"] for x in w)
        n_t = sum(x["less_wall_time"] for x in w)
        ok = n_e == len(w) and n_t == len(w)
        targets[f"gsaa_beats_de_{name}"] = target(
            f"GSAA: fewer evaluations and less wall than DE to the floor, every seed, {name} bounds",
            f"{n_e}/{len(w)} fewer evaluations, {n_t}/{len(w)} less time", ok,
            seeds_fewer_evaluations=n_e, seeds_less_wall_time=n_t, seeds=len(w))
    res["targets"] = targets
    return res


def render(res: dict) -> str:
    out = []
    for name, s in res["settings"].items():
        rows = []
        for solver in SOLVERS:
            m = s["summary"][solver]
            rows.append([solver, f"{m['reached']}/{m['seeds']}", mmm(m["evaluations"]), mmm(m["wall_s"], 1e3),
                         mmm(m["best_over_floor"])])
        w = s["gsaa_vs_de"]
        out.append(table(
            f"3. time to the floor, {name} bounds ({s['config']}; n_free={s['n_free']}, P={s['population']}, "
            f"F*={s['F_star']:.4g}, target {res['floor_factor']} F*; {s['seeds']} seeds, wall median of "
            f"{s['wall_repeats']}; budget {s['evaluation_budget']:,} evals, DA maxfun {s['dual_annealing_maxfun']:,})",
            ["solver", "reached", "evaluations median [min, max]", "wall ms median [min, max]", "best / F*"], rows))
        g = s["runs"]["gsaa"]
        rows = []
        for seed, (gr, dr, x) in enumerate(zip(g, s["runs"]["de"], w, strict=True)):
            rows.append([seed, gr["evaluations"], dr["evaluations"], gr["wall_s"] * 1e3, dr["wall_s"] * 1e3,
                         x["fewer_evaluations"] and x["less_wall_time"], gr["generations"], gr["runs"],
                         gr["best_over_floor"]])
        out.append(table(f"   GSAA vs DE per seed, {name} bounds",
                         ["seed", "gsaa evals", "de evals", "gsaa ms", "de ms", "gsaa wins", "gsaa generations",
                          "gsaa runs", "gsaa F/F*"], rows))
    return "\n".join(out)
