"""Section 5: the global-search suite: GSAA against DE and CMA-ES on the problems a global stage is for.

Problems (every instance searches the identified set of the rank analysis at the nominal arm,
inside the named optimizer config's box, through Objective.evaluate: one numba kernel for all):

- 4axis-default   sample_sessions/paper-table2.h5, configs/gsaa.yaml (theta +-0.01 rad);
- 4axis-wide      the floor section's wide session (zero offsets up to 0.3 rad), configs/gsaa-wide.yaml;
- 4axis-zeros-1p  ccmma-4dof with random errors plus encoder zero offsets drawn uniformly in
                  +-2.6 rad on every revolute joint, one placement, configs/gsaa-unknown-zeros.yaml;
- 4axis-zeros-2p  the same with a second, rising placement;
- 6axis-2p/-3p    configs/aacmm-6axis.yaml (tool offset), random errors, 2 or 3 placements (rising ones);
- 7axis-3p        configs/aacmm-7axis.yaml, random errors, 3 placements.

Every instance but 4axis-default and 4axis-wide is simulated from the seed (errors, offsets, noise),
and the seed is also the solvers' seed. Seeds 0-9 are the tuning seeds, 10-19 the unseen ones,
reported apart. F* = LM (ccmma_cli.polish) from the true errors on the identified set; success =
best objective <= 1.01 F*. Solvers:

- gsaa        ccmma's Gsaa with the config's settings and its own stopping rule (success only if it
              reaches the floor before it stops);
- gsaa+lm     what `ccmma calibrate` runs: Gsaa to its own stop, then the LM polish;
- de          scipy differential_evolution (P = 60 with the nominal arm in row 0, vectorized,
              deferred updating, polish off, tol 0), to the target or the budget;
- de+lm       scipy DE with its own stopping rule (tol 0.01), then the same LM polish;
- cma         pycma (`pip install '.[bench]'`), unit box, x0 = nominal, sigma0 = 0.3, IPOP
              restarts (population doubled, x0 uniform in the box) to the target or the budget;
- lm          LM polish from the nominal arm (one deterministic run);
- multistart  LM from the nominal arm, then from uniform draws in the box, to the target (at most
              30 starts).

Evaluations are individuals through the objective (an LM Jacobian counts 2 n_free); the evaluations
and wall time "to the floor" are those at the first evaluation <= 1.01 F*. The two pipelines of the
wall-time target (gsaa+lm, de+lm) are each run 3 times per instance and keep their least wall time
(the same result each time), so that a burst of other processes does not decide the comparison.
"""

from __future__ import annotations

import dataclasses
import math
import os
import sys
import time

import numpy as np

from benchmarks.common import TABLE2_SESSION, spread, table, target
from benchmarks.floor import THETA_OFFSETS, Problem
from ccmma_cli import identify
from ccmma_cli.arm import PAPER_TABLE2, load_arm
from ccmma_cli.gsaa import Gsaa, GsaaSettings
from ccmma_cli.objective import Objective
from ccmma_cli.polish import polish
from ccmma_cli.session import read_session, read_truth
from ccmma_cli.settings import PolishSettings, load_optimizer
from ccmma_cli.simulate import Placement, error_table, simulate_session

FLOOR_FACTOR = 1.01
ZERO_OFFSET_RAD = 2.6
TUNING_SEEDS = tuple(range(10))
UNSEEN_SEEDS = tuple(range(10, 20))
SOLVERS = ("gsaa", "gsaa+lm", "de", "de+lm", "cma", "lm", "multistart")
P_4 = [Placement(700, -450, 0, 90), Placement(700, -450, -200, 90, 20)]
P_6 = [Placement(700, -450, 0, 90), Placement(600, -400, -300, 60, 25), Placement(-300, 700, -100, 0, -20)]

PROBLEMS = {
    # name: (arm, config, placements, poses per hole, zero offsets)
    "4axis-default": ("ccmma-4dof", None, None, None, False),
    "4axis-wide": ("ccmma-4dof", "gsaa-wide", None, None, False),
    "4axis-zeros-1p": ("ccmma-4dof", "gsaa-unknown-zeros", P_4[:1], 30, True),
    "4axis-zeros-2p": ("ccmma-4dof", "gsaa-unknown-zeros", P_4, 20, True),
    "6axis-2p": ("aacmm-6axis", None, P_6[:2], 20, False),
    "6axis-3p": ("aacmm-6axis", None, P_6, 15, False),
    "7axis-3p": ("aacmm-7axis", None, P_6, 15, False),
}
QUICK_PROBLEMS = ("4axis-default", "4axis-zeros-2p")


@dataclasses.dataclass
class Instance(Problem):
    """A problem of the floor section's kind (population(), residuals()) drawn from a seed."""

    seed: int = 0

    def full(self, x: np.ndarray) -> np.ndarray:
        e = np.zeros(self.objective.n_params)
        e[self.free] = x
        return e


def make_instance(problem: str, seed: int) -> Instance:
    arm_name, config_name, placements, poses, zeros = PROBLEMS[problem]
    arm = load_arm(arm_name)
    config = load_optimizer(config_name)
    if problem == "4axis-default":
        session, errors = read_session(TABLE2_SESSION), read_truth(TABLE2_SESSION).errors
    elif problem == "4axis-wide":
        errors = PAPER_TABLE2.copy()
        errors[:, 4] += THETA_OFFSETS
        session, _ = simulate_session(arm, errors, [Placement(700, -450, 0, 90)], poses_per_hole=50, seed=21)
    else:
        rng = np.random.default_rng(1000 + seed)
        errors = error_table("random", arm, rng)
        if zeros:
            # the encoders read the whole turn (as a real arm's do): with a zero offset of up to
            # 2.6 rad a +-145 degree range would leave holes of the board out of reach
            ranges = arm.ranges.copy()
            ranges[arm.revolute] = (-math.pi, math.pi)
            arm = dataclasses.replace(arm, ranges=ranges)
            errors[arm.revolute, 4] += rng.uniform(-ZERO_OFFSET_RAD, ZERO_OFFSET_RAD, size=int(arm.revolute.sum()))
        session, _ = simulate_session(arm, errors, placements, poses_per_hole=poses, seed=2000 + seed)
    objective = Objective.from_session(arm, session)
    n = objective.n_params
    ident = identify.analyse(objective, np.zeros(n), config.tolerance)
    free = ident.free_index
    half = config.bounds.half_widths(arm.n_joints)[free]
    truth = np.asarray(errors, dtype=np.float64).ravel()
    start = np.zeros(n)
    start[free] = truth[free]
    pol = polish(objective, start, free, PolishSettings(max_nfev=1000, ftol=1e-14))
    F_true = float(objective.evaluate(start[None, :])[0])
    F_star = min(pol.fun, F_true)
    F0 = float(objective.evaluate(np.zeros((1, n)))[0])
    return Instance(name=problem, objective=objective, config=config, free=free, half=half, F_star=F_star,
                    target=FLOOR_FACTOR * F_star, F_nominal=F0, identified=ident.identified,
                    truth_in_box=[float(v) for v in truth[free] / half], seed=seed)


class Counter:
    """Wraps the population objective: individuals evaluated, and the count and wall time at the
    first evaluation at or below the target."""

    def __init__(self, inst: Instance):
        self.inst = inst
        self.n = 0
        self.best = np.inf
        self.hit_n = None
        self.hit_s = None
        self.t0 = time.perf_counter()

    def __call__(self, x: np.ndarray) -> np.ndarray:
        F = self.inst.population(x)
        if self.hit_n is None:
            hit = np.flatnonzero(F <= self.inst.target)
            if hit.size:
                self.hit_n = self.n + int(hit[0]) + 1
                self.hit_s = time.perf_counter() - self.t0
        self.n += F.size
        self.best = min(self.best, float(F.min()))
        return F

    def add(self, n: int, F: float) -> None:
        """Book n evaluations done elsewhere (an LM run) that ended at objective F."""
        self.n += n
        if self.hit_n is None and F <= self.inst.target:
            self.hit_n, self.hit_s = self.n, time.perf_counter() - self.t0
        self.best = min(self.best, F)

    def result(self, **extra) -> dict:
        out = {"reached": self.hit_n is not None, "evaluations": self.n, "wall_s": time.perf_counter() - self.t0,
               "evaluations_to_floor": self.hit_n, "wall_s_to_floor": self.hit_s,
               "best_over_floor": self.best / self.inst.F_star}
        out.update(extra)
        return out


def _lm(inst: Instance, start_free: np.ndarray, cnt: Counter) -> float:
    pol = polish(inst.objective, inst.full(start_free), inst.free, inst.config.polish)
    cnt.add(int(pol.nfev + 2 * inst.free.size * pol.njev + 1), float(pol.fun))
    return float(pol.fun)


def run_gsaa(inst: Instance, seed: int, with_lm: bool) -> dict:
    cnt = Counter(inst)
    solver = Gsaa(cnt, -inst.half, inst.half, inst.config.gsaa, np.random.default_rng(seed),
                  x0=np.zeros(inst.free.size), polish_follows=with_lm)
    res = solver.solve(target=None if with_lm else inst.target)
    extra = {"generations": int(res.nit), "runs": len(res.runs) + (0 if solver.done else 1),
             "message": res.message, "gsaa_over_floor": res.fun / inst.F_star}
    if with_lm:
        _lm(inst, res.x, cnt)
    return cnt.result(**extra)


def run_de(inst: Instance, seed: int, budget: int, with_lm: bool) -> dict:
    from scipy.optimize import differential_evolution

    P = 60
    cnt = Counter(inst)
    rng = np.random.default_rng(seed)
    init = rng.uniform(-inst.half, inst.half, size=(P, inst.free.size))
    init[0] = 0.0

    def callback(intermediate_result):   # scipy passes an OptimizeResult to a parameter of this name
        return bool(intermediate_result.fun <= inst.target)

    kw = {"tol": 0.0, "atol": 0.0, "callback": callback} if not with_lm else {}
    bounds = list(zip(-inst.half, inst.half, strict=True))
    res = differential_evolution(lambda x: cnt(np.ascontiguousarray(x.T)), bounds, init=init, vectorized=True,
                                 updating="deferred", polish=False, maxiter=budget // P, rng=rng, **kw)
    extra = {"generations": int(res.nit)}
    if with_lm:
        _lm(inst, np.asarray(res.x), cnt)
    return cnt.result(**extra)


def run_cma(inst: Instance, seed: int, budget: int) -> dict:
    import cma

    cnt = Counter(inst)
    n = inst.free.size
    lo, span = -inst.half, 2 * inst.half
    rng = np.random.default_rng(seed)
    x0 = np.full(n, 0.5)
    popsize = 4 + int(3 * math.log(n))
    restarts = 0
    while cnt.n < budget and cnt.hit_n is None:
        opts = {"bounds": [0.0, 1.0], "popsize": popsize, "seed": 1 + seed * 1000 + restarts, "verbose": -9,
                "ftarget": inst.target, "maxfevals": budget - cnt.n, "tolflatfitness": 10}
        es = cma.CMAEvolutionStrategy(x0, 0.3, opts)
        while not es.stop() and cnt.hit_n is None:
            X = np.asarray(es.ask())
            F = cnt(lo + X * span)
            es.tell(list(X), list(F))
        restarts += 1
        popsize *= 2
        x0 = rng.random(n)
    return cnt.result(restarts=restarts - 1)


def run_lm(inst: Instance) -> dict:
    cnt = Counter(inst)
    _lm(inst, np.zeros(inst.free.size), cnt)
    return cnt.result()


def run_multistart(inst: Instance, seed: int, starts: int = 30) -> dict:
    cnt = Counter(inst)
    rng = np.random.default_rng(seed)
    k = 0
    for k in range(starts):
        x = np.zeros(inst.free.size) if k == 0 else rng.uniform(-inst.half, inst.half)
        _lm(inst, x, cnt)
        if cnt.hit_n is not None:
            break
    return cnt.result(starts=k + 1)


GSAA_OVERRIDES: dict = {}   # `--set key=value,...`: GSAA settings to try (tuning), applied to every instance


def run_instance(inst: Instance, budget: int, solvers=SOLVERS) -> dict:
    if GSAA_OVERRIDES:
        inst.config = dataclasses.replace(inst.config, gsaa=dataclasses.replace(inst.config.gsaa, **GSAA_OVERRIDES))
    inst.population(np.zeros((2, inst.free.size)))   # warm the kernel
    s = inst.seed
    fns = {"gsaa": lambda: run_gsaa(inst, s, False), "gsaa+lm": lambda: run_gsaa(inst, s, True),
           "de": lambda: run_de(inst, s, budget, False), "de+lm": lambda: run_de(inst, s, budget, True),
           "cma": lambda: run_cma(inst, s, budget), "lm": lambda: run_lm(inst),
           "multistart": lambda: run_multistart(inst, s)}
    return {k: _min_wall(fns[k]) if k in WALL_PAIR else fns[k]() for k in solvers}


WALL_PAIR = ("gsaa+lm", "de+lm")   # the wall-time target compares these two
WALL_REPEATS = 3


def _min_wall(fn) -> dict:
    """Run a pipeline WALL_REPEATS times and keep the least wall time (to the end and to the
    floor): the result should be the same bit for bit every time (recorded), and on a shared machine the
    least time is the one least inflated by other processes. Both pipelines get the same treatment."""
    runs = [fn() for _ in range(WALL_REPEATS)]
    out = dict(runs[0])
    # recorded, not raised: a difference here is a finding about the objective or the polish
    out["repeats_identical"] = all((r["evaluations"], r["best_over_floor"]) == (out["evaluations"],
                                                                             out["best_over_floor"]) for r in runs)
    if not out["repeats_identical"]:
        print(f"   suite: repeated runs differ: {[(r['evaluations'], r['best_over_floor']) for r in runs]}",
              file=sys.stderr, flush=True)
    out["wall_s"] = min(r["wall_s"] for r in runs)
    if out["wall_s_to_floor"] is not None:
        out["wall_s_to_floor"] = min(r["wall_s_to_floor"] for r in runs)
    out["wall_s_repeats"] = [r["wall_s"] for r in runs]
    return out


def summarise(runs: list[dict]) -> dict:
    ok = [r for r in runs if r["reached"]]
    return {"seeds": len(runs), "reached": len(ok),
            "evaluations_to_floor": spread(r["evaluations_to_floor"] for r in ok),
            "wall_s_to_floor": spread(r["wall_s_to_floor"] for r in ok),
            "evaluations": spread(r["evaluations"] for r in runs),
            "wall_s": spread(r["wall_s"] for r in runs),
            "failed_best_over_floor": spread(r["best_over_floor"] for r in runs if not r["reached"])}


def run(quick: bool, problems=None, seed_sets=None, solvers=SOLVERS, budget=None) -> dict:
    budget = budget or (50_000 if quick else 200_000)
    problems = problems or (QUICK_PROBLEMS if quick else tuple(PROBLEMS))
    seed_sets = seed_sets or ({"unseen": UNSEEN_SEEDS[:2]} if quick else {"tuning": TUNING_SEEDS,
                                                                          "unseen": UNSEEN_SEEDS})
    out = {"floor_factor": FLOOR_FACTOR, "budget": budget, "problems": {}}
    for name in problems:
        entry = {"sets": {}}
        for set_name, seeds in seed_sets.items():
            per = {k: [] for k in solvers}
            inst_info = []
            for seed in seeds:
                inst = make_instance(name, seed)
                inst_info.append({"seed": seed, "F_star": inst.F_star, "F_nominal": inst.F_nominal,
                                  "n_free": int(inst.free.size),
                                  "max_true_over_half": float(np.max(np.abs(inst.truth_in_box)))})
                for k, r in run_instance(inst, budget, solvers).items():
                    r["seed"] = seed
                    per[k].append(r)
                print(f"   suite: {name} seed {seed}: " + ", ".join(
                    f"{k} {'ok' if v[-1]['reached'] else 'no'} {v[-1]['evaluations_to_floor'] or v[-1]['evaluations']}"
                    for k, v in per.items()), file=sys.stderr, flush=True)
            entry["sets"][set_name] = {"instances": inst_info, "summary": {k: summarise(v) for k, v in per.items()},
                                       "runs": per}
        entry["n_free"] = entry["sets"][next(iter(seed_sets))]["instances"][0]["n_free"]
        out["problems"][name] = entry
    out["targets"] = _targets(out, "unseen" if "unseen" in seed_sets else next(iter(seed_sets)), solvers)
    return out


def _med(summary: dict, solver: str, key: str):
    s = summary.get(solver)
    return None if s is None else s[key]["median"]


def _targets(out: dict, set_name: str, solvers) -> dict:
    t = {}
    if "gsaa" not in solvers:
        return t
    for name, entry in out["problems"].items():
        sm = entry["sets"][set_name]["summary"]
        n = sm["gsaa"]["seeds"]
        t[f"gsaa_alone_floor_{name}"] = target(f"GSAA alone reaches {FLOOR_FACTOR} F* on every {set_name} seed, {name}",
                                               f"{sm['gsaa']['reached']}/{n}", sm["gsaa"]["reached"] == n)
        g = _med(sm, "gsaa", "evaluations_to_floor")
        if "de" in sm:
            d = _med(sm, "de", "evaluations_to_floor")
            t[f"gsaa_fewer_evals_than_de_{name}"] = target(
                f"GSAA median evaluations to the floor < DE's, {name}", f"{g} vs {d}",
                g is not None and d is not None and g < d)
        if "cma" in sm:
            c = _med(sm, "cma", "evaluations_to_floor")
            t[f"gsaa_evals_within_1.5x_cma_{name}"] = target(
                f"GSAA median evaluations to the floor <= 1.5 x CMA-ES's, {name}",
                None if g is None or c is None else g / c, g is not None and c is not None and g <= 1.5 * c)
        if "gsaa+lm" in sm and "de+lm" in sm:
            gl, dl = _med(sm, "gsaa+lm", "wall_s"), _med(sm, "de+lm", "wall_s")
            ok = sm["gsaa+lm"]["reached"] == n and gl <= dl
            t[f"gsaa_lm_floor_and_wall_le_de_lm_{name}"] = target(
                f"GSAA + LM reaches the floor on every seed with median wall <= DE + LM's, {name}",
                f"{sm['gsaa+lm']['reached']}/{n}, {gl:.3g} s vs {dl:.3g} s", ok)
    return t


def render(res: dict) -> str:
    out = []
    for name, entry in res["problems"].items():
        for set_name, s in entry["sets"].items():
            rows = []
            for solver, m in s["summary"].items():
                rows.append([solver, f"{m['reached']}/{m['seeds']}", m["evaluations_to_floor"]["median"],
                             m["wall_s_to_floor"]["median"], m["evaluations"]["median"], m["wall_s"]["median"],
                             m["failed_best_over_floor"]["median"]])
            out.append(table(f"5. suite: {name} (n_free={entry['n_free']}), {set_name} seeds "
                             f"{s['instances'][0]['seed']}-{s['instances'][-1]['seed']}, budget {res['budget']:,}",
                             ["solver", "reached", "evals to floor", "s to floor", "evals", "s",
                              "failures F/F*"], rows))
    return "\n".join(out)


def markdown(res: dict, set_name: str = "unseen") -> str:
    """The README's table: per problem, reached / seeds and median evaluations to the floor (or the
    median F/F* of the failures) per solver, and the median wall time of the two pipelines."""
    def cell(m, wall=False):
        head = f"{m['reached']}/{m['seeds']}"
        if m["reached"]:
            v = m["wall_s"]["median"] if wall else m["evaluations_to_floor"]["median"]
            head += f", {v * 1e3:.0f} ms" if wall else f", {v:,.0f}"
        if m["reached"] < m["seeds"]:
            head += f" (failures {m['failed_best_over_floor']['median']:.3g}× F*)"
        return head

    cols = [("gsaa", False), ("cma", False), ("de", False), ("gsaa+lm", True), ("de+lm", True), ("lm", False),
            ("multistart", False)]
    head = ["problem", "n free", "GSAA alone", "CMA-ES (IPOP)", "scipy DE", "GSAA + LM (wall)", "DE + LM (wall)",
            "LM from nominal", "multistart LM"]
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, entry in res["problems"].items():
        sm = entry["sets"][set_name]["summary"]
        out.append("| " + " | ".join([name, str(entry["n_free"])] + [cell(sm[k], w) if k in sm else "-"
                                                                       for k, w in cols]) + " |")
    return "\n".join(out)


def merge(parts: list[dict]) -> dict:
    """One result from runs of disjoint problem groups (run side by side to share a loaded machine);
    targets recomputed on the merged problems."""
    out = {"floor_factor": FLOOR_FACTOR, "budget": parts[0]["budget"], "problems": {},
           "merged_from_parallel_runs": len(parts)}
    for part in parts:
        for name, entry in part["problems"].items():
            into = out["problems"].setdefault(name, {"sets": {}, "n_free": entry["n_free"]})
            for set_name, st in entry["sets"].items():
                dst = into["sets"].setdefault(set_name, {"instances": [], "runs": {k: [] for k in st["runs"]}})
                dst["instances"] += st["instances"]
                for k, v in st["runs"].items():
                    dst["runs"][k] += v
    for entry in out["problems"].values():
        for st in entry["sets"].values():
            order = np.argsort([i["seed"] for i in st["instances"]], kind="stable")
            st["instances"] = [st["instances"][i] for i in order]
            st["runs"] = {k: sorted(v, key=lambda r: r["seed"]) for k, v in st["runs"].items()}
            st["summary"] = {k: summarise(v) for k, v in st["runs"].items()}
    sets = next(iter(out["problems"].values()))["sets"]
    solvers = tuple(next(iter(sets.values()))["summary"])
    out["targets"] = _targets(out, "unseen" if "unseen" in sets else next(iter(sets)), solvers)
    return out


if __name__ == "__main__":
    import argparse
    import json

    ap = argparse.ArgumentParser()
    ap.add_argument("--problems", default=",".join(PROBLEMS))
    ap.add_argument("--seeds", default="0-9")
    ap.add_argument("--solvers", default=",".join(SOLVERS))
    ap.add_argument("--budget", type=int, default=200_000)
    ap.add_argument("--json", default=None)
    ap.add_argument("--set", default="", help="GSAA settings to override, e.g. population=4,crossover_floor=1.0")
    ap.add_argument("--merge", default=None, help="comma-separated JSON files of this script to merge ...")
    ap.add_argument("--into", default=None, help="... into this results.json, as its 'suite' section")
    a = ap.parse_args()
    if a.merge:
        res = merge([json.loads(open(f).read()) for f in a.merge.split(",")])
        print(render(res))
        print(markdown(res))
        if a.into:
            with open(a.into) as f:
                doc = json.load(f)
            res["section_cpu"] = {"other_processes_cores": None, "loadavg_at_merge": list(os.getloadavg()),
                                  "note": "run with `python -m benchmarks.suite`, problem groups side by side"}
            doc["suite"] = res
            doc["targets"] = [t for t in doc.get("targets", []) if t.get("section") != "suite"]
            doc["targets"] += [{"section": "suite", "name": k, **v} for k, v in res["targets"].items()]
            with open(a.into, "w") as f:
                f.write(json.dumps(doc, indent=2, default=float) + "\n")
        sys.exit(0)
    for item in filter(None, a.set.split(",")):
        key, value = item.split("=")
        GSAA_OVERRIDES[key] = type(getattr(GsaaSettings(), key))(float(value) if "." in value or "e" in value
                                                                 else int(value))
    lo, hi = (int(v) for v in a.seeds.split("-"))
    set_name = "unseen" if lo >= UNSEEN_SEEDS[0] else "tuning" if hi <= TUNING_SEEDS[-1] else "seeds"
    res = run(False, problems=a.problems.split(","), seed_sets={set_name: tuple(range(lo, hi + 1))},
              solvers=tuple(a.solvers.split(",")), budget=a.budget)
    print(render(res))
    for k, v in res["targets"].items():
        print(("MET     " if v["met"] else "NOT MET ") + k, v["value"])
    if a.json:
        with open(a.json, "w") as f:
            json.dump(res, f, indent=1, default=float)
    sys.exit(0)
