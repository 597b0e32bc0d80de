"""Issue 6: outlier rejection and operator mistakes caught before fitting."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from ccmma_cli.arm import PAPER_TABLE2, load_arm
from ccmma_cli.calibration import calibrate
from ccmma_cli.cli import app
from ccmma_cli.errors import CalibrationError, SessionError
from ccmma_cli.objective import Objective
from ccmma_cli.session import read_session, write_session
from ccmma_cli.settings import load_optimizer
from ccmma_cli.simulate import NoiseModel, Placement, simulate_session

SAMPLES = Path(__file__).resolve().parent.parent / "sample_sessions"
runner = CliRunner()


@pytest.fixture(scope="module")
def arm():
    return load_arm("ccmma-4dof")


@pytest.mark.parametrize("fraction,seed", [(0.01, 31), (0.02, 32)])
def test_rejection_recovers_the_floor_on_a_clean_held_out_session(arm, fraction, seed):
    noisy, truth = simulate_session(arm, PAPER_TABLE2, [Placement(700, -450, 0, 90)], poses_per_hole=50, seed=seed,
                                    noise=NoiseModel(outlier_fraction=fraction))
    injected = set(truth.attrs["outlier_indices"])
    assert len(injected) == round(fraction * noisy.n_samples)
    held, _ = simulate_session(arm, PAPER_TABLE2, [Placement(600, -400, 150, 80)], poses_per_hole=50, seed=seed + 100)
    obj = Objective.from_session(arm, held)
    floor = obj.stats(PAPER_TABLE2).position.mean_mm
    cfg = load_optimizer(None)
    robust = calibrate(arm, noisy, cfg, seed=0)
    plain = calibrate(arm, noisy, cfg, seed=0, reject=False)
    assert {e["index"] for e in robust.excluded} == injected   # every slipped needle found, nothing else
    assert not plain.excluded
    ratio_robust = obj.stats(robust.errors).position.mean_mm / floor
    ratio_plain = obj.stats(plain.errors).position.mean_mm / floor
    print(f"outliers {fraction:.0%}: held-out position mean / floor with rejection {ratio_robust:.4f}, "
          f"without {ratio_plain:.4f}")
    assert ratio_robust <= 1.05
    assert ratio_plain > ratio_robust + 0.01   # measurably worse without rejection


def test_the_reported_statistics_are_those_of_the_samples_used_at_the_reported_errors(arm):
    # calibrate reuses the last rejection round's statistics as `after` when nothing moved since;
    # they must be what a fresh evaluation on the samples finally used gives, bit for bit
    session = read_session(SAMPLES / "paper-outliers.h5")
    cal = calibrate(arm, session, load_optimizer(None), seed=0)
    assert cal.excluded and not cal.used.all()
    keep = cal.used
    fresh = Objective(arm, session.readings[keep], session.hole[keep], session.placement[keep],
                      session.design_board)
    for got, x in ((cal.after, cal.errors), (cal.before, np.zeros_like(cal.errors))):
        want = fresh.stats(x)
        np.testing.assert_array_equal(got.position_errors_mm, want.position_errors_mm)
        np.testing.assert_array_equal(got.length_errors_mm, want.length_errors_mm)
        assert got.objective == want.objective


def test_statistics_are_recomputed_when_x_moves_after_the_last_rejection_round(arm, monkeypatch):
    # the reuse above must not survive a move of x after the rejection rounds (here an alias fold
    # that shifts one identified error): `after` is then the statistics at the reported errors
    import types

    from ccmma_cli import calibration as calibration_module
    session = read_session(SAMPLES / "paper-outliers.h5")
    cfg = load_optimizer(None)
    moved = {}

    def shifted(arm_, x, box_half, value):
        y = x.copy()
        k = int(np.flatnonzero(x)[0])
        y[k] += 1e-4 * max(abs(x[k]), 1e-3)
        moved["k"] = k
        return types.SimpleNamespace(x=y, changed=False, moves=())

    monkeypatch.setattr(calibration_module.aliases, "fold", shifted)
    cal = calibrate(arm, session, cfg, seed=0)
    assert "k" in moved and cal.excluded
    keep = cal.used
    fresh = Objective(arm, session.readings[keep], session.hole[keep], session.placement[keep],
                      session.design_board).stats(cal.errors)
    np.testing.assert_array_equal(cal.after.position_errors_mm, fresh.position_errors_mm)
    assert cal.after.objective == fresh.objective


def test_rejection_excludes_nothing_on_a_clean_session(arm):
    cal = calibrate(arm, read_session(SAMPLES / "paper-table2.h5"), load_optimizer(None), seed=0)
    assert cal.excluded == () and cal.used.all()


def test_excluded_samples_are_reported(tmp_path):
    r = runner.invoke(app, ["calibrate", str(SAMPLES / "paper-outliers.h5"), "-o", str(tmp_path / "c"), "-q",
                            "--json"])
    assert r.exit_code == 0, r.output
    import json
    doc = json.loads(r.stdout)
    exc = doc["rejection"]["excluded"]
    assert len(exc) == 5 and all(e["error_mm"] > 0.5 for e in exc)
    assert doc["session"]["samples_used"] == 495
    r = runner.invoke(app, ["calibrate", str(SAMPLES / "paper-outliers.h5"), "-o", str(tmp_path / "c"), "-q",
                            "--force"])
    assert "excluded as outliers (5" in " ".join(r.output.split())
    r = runner.invoke(app, ["calibrate", str(SAMPLES / "paper-outliers.h5"), "-o", str(tmp_path / "c"), "-q",
                            "--force", "--no-reject", "--json"])
    assert json.loads(r.stdout)["rejection"] == {**doc["rejection"], "enabled": False, "excluded": []}


def _session_file(tmp_path, arm, **changes):
    s, truth = simulate_session(arm, PAPER_TABLE2, [Placement(700, -450, 0, 90)], n_holes=4, poses_per_hole=6, seed=5)
    path = tmp_path / "s.h5"
    write_session(path, s, truth, force=True)
    return path


def test_degrees_logged_as_radians_are_refused_naming_the_column(tmp_path, arm):
    path = _session_file(tmp_path, arm)
    with h5py.File(path, "a") as f:
        f["readings"][:, 2] = np.rad2deg(f["readings"][:, 2])   # a degree log in a column declared rad
    with pytest.raises(SessionError, match=r"column 3 .*'rad'.*degrees"):
        read_session(path)
    r = runner.invoke(app, ["calibrate", str(path), "-o", str(tmp_path / "c")])
    assert r.exit_code == 2 and "units[2]" in r.output and "Traceback" not in r.output


def test_a_hole_with_fewer_than_3_samples_is_refused(tmp_path, arm):
    path = _session_file(tmp_path, arm)
    with h5py.File(path, "a") as f:
        hole = f["hole"][()]
        hole[np.flatnonzero(hole == 3)[:4]] = 2        # hole 3 keeps 2 samples
        f["hole"][...] = hole
    r = runner.invoke(app, ["calibrate", str(path), "-o", str(tmp_path / "c")])
    assert r.exit_code == 2 and "hole 3" in r.output and "/hole" in r.output


def test_one_hole_placement_and_out_of_range_readings_are_warnings(tmp_path, arm):
    s, truth = simulate_session(arm, PAPER_TABLE2, [Placement(700, -450, 0, 90), Placement(700, -450, 100, 90)],
                                n_holes=4, poses_per_hole=8, seed=6)
    keep = ~((s.placement == 1) & (s.hole != 0))       # placement 1 keeps hole 0 only
    readings = s.readings[keep].copy()
    # beyond the arm's +-145 deg; two samples, within the outlier budget (5 % of 40): with a third the
    # fit is spoilt (mean position error after > before) and the calibration is implausible
    readings[:2, 3] = np.deg2rad(150.0)
    import dataclasses
    s2 = dataclasses.replace(s, readings=readings, hole=s.hole[keep], placement=s.placement[keep],
                             time_s=None if s.time_s is None else s.time_s[keep])
    path = tmp_path / "w.h5"
    write_session(path, s2, truth)
    r = runner.invoke(app, ["calibrate", str(path), "-o", str(tmp_path / "c"), "-q"])
    assert r.exit_code == 0, r.output
    text = " ".join(r.output.split())
    assert "placement 1 has only one hole (8 samples)" in text
    assert "joint 4 (q4): 2 reading(s) outside the arm's range [-145, 145] deg" in text


def test_an_arm_name_mismatch_is_refused_unless_forced(tmp_path, arm):
    path = tmp_path / "renamed.h5"
    s, truth = simulate_session(arm, PAPER_TABLE2, [Placement(700, -450, 0, 90)], poses_per_hole=10, seed=7)
    import dataclasses
    write_session(path, dataclasses.replace(s, arm_name="arm-in-the-lab"), truth)
    with pytest.raises(CalibrationError, match="arm-in-the-lab"):
        calibrate(arm, read_session(path), load_optimizer(None))
    r = runner.invoke(app, ["calibrate", str(path), "--arm", "ccmma-4dof", "-o", str(tmp_path / "c"), "-q"])
    assert r.exit_code == 2 and "--force-arm" in r.output
    r = runner.invoke(app, ["calibrate", str(path), "--arm", "ccmma-4dof", "--force-arm", "-o", str(tmp_path / "c"),
                            "-q"])
    assert r.exit_code == 0, r.output
