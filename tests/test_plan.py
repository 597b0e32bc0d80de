"""Issue 8: ccmma plan."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import least_squares

from ccmma_cli.arm import load_arm
from ccmma_cli.objective import Objective
from ccmma_cli.plan import PlanSpec, make_plan
from ccmma_cli.settings import load_optimizer
from ccmma_cli.simulate import Placement, error_table, simulate_session

HORIZONTAL = Placement(700, -450, 0, 90)


@pytest.fixture(scope="module")
def arm():
    return load_arm("ccmma-4dof")


@pytest.fixture(scope="module")
def report(arm):
    return make_plan(arm, PlanSpec((HORIZONTAL,)), load_optimizer(None), seed=0)


def test_one_horizontal_placement_sets(report):
    assert {"l1", "d1", "theta1", "theta2", "d2", "d3", "d4", "alpha4", "beta4"} <= set(report["fixed"])
    assert {"l2", "l3", "l4", "theta3", "theta4"} <= set(report["identified"])
    assert {"alpha1", "beta1"} <= set(report["weak"])
    for name in report["fixed"]:
        assert report["reasons"][name]
    assert report["rank"] == len(report["identified"]) and report["condition_number"] > 1


def test_the_plan_finds_which_change_helps_which_tilt(report):
    changes = {c["change"]: c for c in report["changes"]}
    higher = changes["add a horizontal placement 150 mm higher"]
    assert higher["reachable"] and not {"alpha1", "beta1"} & set(higher["identifies"])
    for tilt in ("alpha1", "beta1"):
        helps = report["helps"][tilt]
        assert helps, tilt
        assert all("rises" in h for h in helps), (tilt, helps)   # only a rising board moves the screw
    assert not any("higher" in h or "twice" in h for n in report["helps"] for h in report["helps"][n])


def test_predicted_uncertainty_agrees_with_the_spread_over_20_sessions(arm):
    spec = PlanSpec((HORIZONTAL,), poses_per_hole=20)
    cfg = load_optimizer(None)
    pred = make_plan(arm, spec, cfg, seed=0, search=False)
    names = arm.parameter_names
    free = np.array(sorted(names.index(n) for n in pred["identified"]))
    rng = np.random.default_rng(7)
    deviations = []
    for k in range(20):
        truth = error_table("random", arm, rng, scale=0.5)
        session, _ = simulate_session(arm, truth, [HORIZONTAL], poses_per_hole=20, seed=100 + k)
        obj = Objective.from_session(arm, session)
        # the identified errors absorb the fixed ones: compare with the fit of the noise-free session
        clean, _ = simulate_session(arm, truth, [HORIZONTAL], poses_per_hole=20, seed=100 + k,
                                    noise=type(spec.noise)(0.0, 0.0, 0.0))
        obj_clean = Objective.from_session(arm, clean)

        def fit(o):
            def res(x):
                e = np.zeros(len(names))
                e[free] = x
                return o.residuals(e[None])[0]
            return least_squares(res, np.zeros(free.size), method="lm", x_scale="jac").x
        deviations.append(fit(obj) - fit(obj_clean))
    spread = np.array(deviations).std(axis=0, ddof=1)
    ratio = {names[k]: float(spread[i] / pred["predicted_uncertainty"][names[k]]) for i, k in enumerate(free)}
    print("spread / predicted:", {k: round(v, 3) for k, v in ratio.items()})
    assert all(1 / 1.5 < r < 1.5 for r in ratio.values()), ratio


def test_trials_report_how_often_each_parameter_is_identified(arm):
    rep = make_plan(arm, PlanSpec((HORIZONTAL,), poses_per_hole=10), load_optimizer(None), trials=3, search=False)
    frac = rep["trials"]["identified_fraction"]
    assert frac["l2"] == 1.0 and frac["theta1"] == 0.0 and frac["d2"] == 0.0


def test_plan_command_json_and_table():
    import json

    from typer.testing import CliRunner

    from ccmma_cli.cli import app
    runner = CliRunner()
    r = runner.invoke(app, ["plan", "--poses-per-hole", "10", "-q", "--json"])
    assert r.exit_code == 0, r.output
    rep = json.loads(r.stdout)
    assert rep["helps"]["alpha1"] and rep["helps"]["beta1"]
    r = runner.invoke(app, ["plan", "--poses-per-hole", "10", "-q"])
    assert r.exit_code == 0 and "changes that identify it" in " ".join(r.output.split())
    r = runner.invoke(app, ["plan", "--placement", "5000,0,0,0", "-q"])
    assert r.exit_code == 2 and "hole" in r.output and "Traceback" not in r.output
