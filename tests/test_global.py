"""The shipped configs for global search: unknown encoder zeros (theta box +-pi) and the 6- and
7-axis portable arms; GSAA alone (no polish) reaching the floor with encoder zeros off by radians."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ccmma_cli import identify
from ccmma_cli.arm import PAPER_TABLE2, load_arm
from ccmma_cli.calibration import calibrate
from ccmma_cli.objective import Objective
from ccmma_cli.polish import polish
from ccmma_cli.settings import Bounds, PolishSettings, load_optimizer
from ccmma_cli.simulate import Placement, error_table, simulate_session


def test_unknown_zeros_config_opens_theta_to_the_whole_turn():
    cfg = load_optimizer("gsaa-unknown-zeros")
    assert cfg.bounds.theta_rad == pytest.approx(math.pi)
    default = Bounds()
    assert (cfg.bounds.l_mm, cfg.bounds.d_mm, cfg.bounds.alpha_rad, cfg.bounds.beta_rad) == \
        (default.l_mm, default.d_mm, default.alpha_rad, default.beta_rad)
    assert cfg.gsaa == load_optimizer(None).gsaa


@pytest.mark.parametrize("name, joints", [("aacmm-6axis", 6), ("aacmm-7axis", 7)])
def test_portable_arm_configs(name, joints):
    arm = load_arm(name)
    assert arm.n_joints == joints and arm.revolute.all()
    alpha = arm.nominal[:, 2]
    # each axis perpendicular to the one before it: alpha alternates +-pi/2, the last frame's is 0
    np.testing.assert_allclose(np.abs(alpha[:-1]), math.pi / 2)
    assert np.all(np.sign(alpha[:-2]) == -np.sign(alpha[1:-1]))
    assert np.linalg.norm(arm.tool_mm) > 50.0
    assert len(arm.assumptions) >= 3 and any("tool" in a for a in arm.assumptions)


def test_portable_arm_sessions_simulate_and_identify():
    for name in ("aacmm-6axis", "aacmm-7axis"):
        arm = load_arm(name)
        errors = error_table("random", arm, np.random.default_rng(3))
        session, _ = simulate_session(arm, errors, [Placement(700, -450, 0, 90), Placement(600, -400, -300, 60, 25)],
                                      poses_per_hole=6, seed=3)
        obj = Objective.from_session(arm, session)
        ident = identify.analyse(obj, np.zeros(obj.n_params), 0.01)
        assert 15 <= ident.rank < obj.n_params


@pytest.mark.slow
def test_gsaa_alone_finds_unknown_zeros():
    """The paper's arm with zero offsets (0, 0.5, -2.6, -1.7) rad and two placements: the GSAA
    without polish, from the shipped config, reaches 1.01x the objective of LM started at the
    truth, and finds the identifiable offsets (theta2 turns the whole arm: not identifiable)."""
    arm = load_arm("ccmma-4dof")
    truth = PAPER_TABLE2.copy()
    truth[:, 4] += (0.0, 0.5, -2.6, -1.7)
    session, _ = simulate_session(arm, truth, [Placement(700, -450, 0, 90), Placement(700, -450, -200, 90, 20)],
                                  poses_per_hole=10, seed=7)
    cfg = load_optimizer("gsaa-unknown-zeros")
    cal = calibrate(arm, session, cfg, seed=0, do_polish=False, reject=False)
    obj = Objective.from_session(arm, session)
    free = cal.identifiability_start.free_index
    start = np.zeros(obj.n_params)
    start[free] = truth.ravel()[free]
    F_star = polish(obj, start, free, PolishSettings(max_nfev=1000, ftol=1e-14)).fun
    assert cal.objective_gsaa <= 1.01 * F_star, (cal.objective_gsaa, F_star, cal.gsaa.message)
    for name in ("theta3", "theta4"):
        k = arm.parameter_names.index(name)
        assert k in free
        assert abs(cal.errors.ravel()[k] - truth.ravel()[k]) < 2e-3
