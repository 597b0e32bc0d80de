"""Plan a calibration before measuring: which errors the planned poses identify, how well, and
which change to the plan would identify the rest.

The planned session is simulated with zero errors (the nominal arm is the truth), then analysed
exactly as `calibrate` analyses a real one: the rank analysis of `identify.analyse`, and the
uncertainties of `identify.uncertainty` at the simulated noise. Candidate changes are tried the
same way and kept when they identify a parameter the plan leaves fixed as weak.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ccmma_cli import identify
from ccmma_cli.arm import ArmModel
from ccmma_cli.errors import SimulationError
from ccmma_cli.objective import Objective
from ccmma_cli.settings import OptimizerConfig
from ccmma_cli.simulate import NoiseModel, Placement, error_table, simulate_session

STRUCTURAL = ("moves every point", "turns every point", "does not move the probe", "no effect of its own")


@dataclass(frozen=True)
class PlanSpec:
    placements: tuple[Placement, ...]
    poses_per_hole: int = 50
    n_holes: int = 10
    pitch_mm: float = 100.0
    noise: NoiseModel = NoiseModel()

    def describe(self) -> dict:
        return {"placements": [str(p) for p in self.placements], "poses_per_hole": self.poses_per_hole,
                "holes": self.n_holes, "pitch_mm": self.pitch_mm,
                "noise": {k: v for k, v in dataclasses.asdict(self.noise).items() if k != "outlier_mm"}}


def _analyse(arm: ArmModel, spec: PlanSpec, config: OptimizerConfig, seed: int, errors=None):
    truth = np.zeros((arm.n_joints, 5)) if errors is None else errors
    session, _ = simulate_session(arm, truth, list(spec.placements), n_holes=spec.n_holes, pitch_mm=spec.pitch_mm,
                                  poses_per_hole=spec.poses_per_hole, noise=spec.noise, seed=seed)
    objective = Objective.from_session(arm, session)
    return objective, identify.analyse(objective, truth.ravel(), config.tolerance)


def _board_center(p: Placement, spec: PlanSpec) -> np.ndarray:
    half = (spec.n_holes - 1) / 2 * spec.pitch_mm
    y, r = np.deg2rad(p.yaw_deg), np.deg2rad(p.rise_deg)
    return np.array([p.x_mm, p.y_mm, p.z_mm]) + half * np.array([np.cos(r) * np.cos(y), np.cos(r) * np.sin(y),
                                                                 np.sin(r)])


def _placement_at(center, yaw_deg: float, rise_deg: float, spec: PlanSpec) -> Placement:
    half = (spec.n_holes - 1) / 2 * spec.pitch_mm
    y, r = np.deg2rad(yaw_deg), np.deg2rad(rise_deg)
    o = center - half * np.array([np.cos(r) * np.cos(y), np.cos(r) * np.sin(y), np.sin(r)])
    return Placement(float(round(o[0], 3)), float(round(o[1], 3)), float(round(o[2], 3)), float(yaw_deg),
                     float(rise_deg))


def candidate_changes(spec: PlanSpec) -> list[tuple[str, list[PlanSpec]]]:
    """Changes to try, each adding one placement around the first one's board centre (or more
    samples). Each change comes with variants, the board centre moved outward, inward or up in
    steps of 150 mm, tried in order until one is reachable: a board turned about its centre may
    cross the arm's dead zone near the base."""
    p0 = spec.placements[0]
    c = _board_center(p0, spec)
    yaw = p0.yaw_deg
    radial = np.append(c[:2] / max(np.linalg.norm(c[:2]), 1e-9), 0.0)
    shifts = [np.zeros(3)] + [k * 150.0 * radial for k in (1, 2, -1)] + [np.array([0, 0, 150.0])]

    def add(yaw_deg, rise_deg, offset=np.zeros(3)):
        return [dataclasses.replace(spec, placements=spec.placements + (
            _placement_at(c + offset + sh, yaw_deg, rise_deg, spec),)) for sh in shifts]
    return [
        ("add a board that rises 20 deg along its length (same heading)", add(yaw, 20.0)),
        ("add a board that rises 20 deg along its length, turned 90 deg", add(yaw + 90.0, 20.0)),
        ("add a horizontal placement 150 mm higher", add(yaw, 0.0, np.array([0, 0, 150.0]))),
        ("add a horizontal placement turned 90 deg", add(yaw + 90.0, 0.0)),
        ("add a horizontal placement 150 mm closer to the base", add(yaw, 0.0, -150.0 * radial)),
        ("record twice the poses per hole", [dataclasses.replace(spec, poses_per_hole=2 * spec.poses_per_hole)]),
    ]


def _length_uncertainty(objective: Objective, errors, free, cov) -> dict:
    """Standard uncertainty that the parameter uncertainty leaves on each hole distance, mm."""
    if free.size == 0:
        return {"rms": 0.0, "max": 0.0}
    J = identify.jacobian(objective, errors, free)[3 * objective.n_samples:]
    J = J / np.sqrt(objective.design.pair_weight)[:, None]   # d ell / d parameter
    var = np.einsum("kn,nm,km->k", J, cov, J)
    sd = np.sqrt(np.clip(var, 0.0, None))
    return {"rms": float(np.sqrt(np.mean(sd ** 2))), "max": float(sd.max())}


def make_plan(arm: ArmModel, spec: PlanSpec, config: OptimizerConfig, seed: int = 0, trials: int = 0,
              search: bool = True, progress=None) -> dict:
    """The plan report as plain types (see the module doc)."""
    if not spec.placements:
        raise SimulationError("a plan needs at least one placement", field="--placement")
    objective, ana = _analyse(arm, spec, config, seed)
    zero = np.zeros(objective.n_params)
    sigma, dof, cov = identify.uncertainty(objective, zero, ana.free_index)
    floor = objective.stats(zero)
    names = arm.parameter_names
    weak_fixed = [n for n in ana.fixed if not ana.reasons[n].startswith(STRUCTURAL)]
    report = {
        "arm": arm.name, "plan": spec.describe(), "seed": seed, "samples": objective.n_samples,
        "identified": list(ana.identified), "fixed": list(ana.fixed),
        "reasons": {n: ana.reasons[n] for n in ana.fixed},
        "weak": weak_fixed,
        "rank": ana.rank, "condition_number": ana.condition_number,
        "strength": {n: ana.strength[n] for n in names},
        "predicted_uncertainty": {names[k]: float(s) for k, s in zip(ana.free_index, sigma, strict=True)},
        "predicted_after": {
            "position": floor.position.to_dict(),
            "length_noise": floor.length.to_dict(),
            "length_from_parameters": _length_uncertainty(objective, zero, ana.free_index, cov),
        },
        "trials": None, "changes": [], "helps": {n: [] for n in weak_fixed},
    }
    if trials:
        rng = np.random.default_rng(seed)
        counts = dict.fromkeys(names, 0)
        for t in range(trials):
            errs = error_table("random", arm, rng)
            _, a = _analyse(arm, spec, config, seed + 1 + t, errors=errs)
            for n in a.identified:
                counts[n] += 1
        report["trials"] = {"count": trials, "identified_fraction": {n: counts[n] / trials for n in names}}
    if search and weak_fixed:
        cands = candidate_changes(spec)
        for i, (label, variants) in enumerate(cands):
            if progress is not None:
                progress(i, len(cands), label)
            why = ""
            for cand in variants:
                try:
                    _, a = _analyse(arm, cand, config, seed)
                    break
                except SimulationError as exc:
                    why = exc.detail
            else:
                report["changes"].append({"change": label, "reachable": False, "why": why})
                continue
            gained = [n for n in weak_fixed if n in a.identified]
            report["changes"].append({"change": label, "reachable": True, "placements": cand.describe()["placements"],
                                      "poses_per_hole": cand.poses_per_hole, "identifies": gained,
                                      "rank": a.rank})
            for n in gained:
                report["helps"][n].append(label)
    return report
