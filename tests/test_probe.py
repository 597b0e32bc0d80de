"""Probe qualification (`ccmma probe`): a new probe on a calibrated arm, without recalibrating the arm."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from cliutil import assert_refused, run

from ccmma_cli import probe
from ccmma_cli.arm import load_arm
from ccmma_cli.design import make_design
from ccmma_cli.kinematics import positions
from ccmma_cli.session import read_session, read_truth, write_session

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "sample_sessions" / "paper-table2.h5"


def one_hole(src: Path, dst: Path, hole: int = 0) -> Path:
    s = read_session(src)
    keep = s.hole == hole
    write_session(dst, dataclasses.replace(s, readings=s.readings[keep], hole=s.hole[keep],
                                           placement=s.placement[keep],
                                           time_s=None if s.time_s is None else s.time_s[keep]), read_truth(src))
    return dst


def ldia_of(arm, errors, tool, s) -> list[float]:
    """L_DIA per hole with a given arm and probe, computed here (not by probe.py)."""
    p = positions(dataclasses.replace(arm, tool_mm=np.asarray(tool, float)), s.readings, errors)
    out = []
    for key in sorted(set(zip(s.placement.tolist(), s.hole.tolist(), strict=True))):
        m = (s.placement == key[0]) & (s.hole == key[1])
        out.append(2 * np.max(np.linalg.norm(p[m] - p[m].mean(axis=0), axis=1)))
    return out


@pytest.fixture(scope="module")
def paper_cal(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("probe4")
    assert run("calibrate", PAPER, "-o", d / "C", "-q").exit_code == 0
    return d


def test_paper_arm_keeps_z_and_recovers_the_in_plane_offset(paper_cal):
    """Parallel axes: the offset along z moves every point alike; x and y are recovered."""
    d = paper_cal
    r = run("simulate", "--tool-mm", "20,5,0", "--holes", 4, "--poses-per-hole", 30, "--seed", 9, "-o", d / "p.h5",
            "-q")
    assert r.exit_code == 0, r.output
    assert list(read_truth(d / "p.h5").attrs["tool_mm"]) == [20.0, 5.0, 0.0]
    r = run("probe", d / "C.yaml", d / "p.h5", "-o", d / "CP", "--json")
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    pr = doc["probe"]
    assert pr["identified"] == ["tool_x", "tool_y"] and pr["fixed"] == ["tool_z"]
    assert "z axis" in pr["fixed_reasons"]["tool_z"]
    for k, true in ((0, 20.0), (1, 5.0)):
        u = pr["tool_uncertainty_mm"][("tool_x", "tool_y")[k]]
        assert abs(pr["tool_mm"][k] - true) <= max(3 * u, 0.005), (pr["tool_mm"], u)
    assert doc["arm_config"]["tool_mm"] == pr["tool_mm"] and pr["tool_mm"][2] == 0.0
    assert all(r["after_mm"] < 0.05 * r["before_mm"] for r in pr["ldia"])
    # every later command uses the new probe; inspect shows it
    assert run("measure", d / "CP.yaml", d / "p.h5", "-o", d / "pts.csv", "-q").exit_code == 0
    r = run("inspect", d / "CP.yaml")
    assert r.exit_code == 0 and "qualified probe: tool_x +20.0" in r.output


def test_refusals(paper_cal, tmp_path):
    d = paper_cal
    # another arm's session
    assert_refused(run("probe", d / "C.yaml", ROOT / "sample_sessions" / "compact-two-placements.h5", "-o",
                       tmp_path / "x"), "compact-4dof", "ccmma-4dof")
    # every sample of a hole taken in one pose: nothing separates the tool from the arm
    s = read_session(PAPER)
    first = {h: np.flatnonzero(s.hole == h)[0] for h in range(10)}
    frozen = dataclasses.replace(s, readings=s.readings[[first[h] for h in s.hole]])
    write_session(tmp_path / "frozen.h5", frozen)
    assert_refused(run("probe", d / "C.yaml", tmp_path / "frozen.h5", "-o", tmp_path / "x"),
                   "cannot be identified", "one pose")
    # an implausible calibration
    cal = yaml.safe_load((d / "C.yaml").read_text())
    cal["plausible"] = False
    cal["checks"][0]["verdict"] = "fail"
    (tmp_path / "bad.yaml").write_text(yaml.safe_dump(cal, sort_keys=False))
    assert_refused(run("probe", tmp_path / "bad.yaml", PAPER, "-o", tmp_path / "x"), "IMPLAUSIBLE")
    assert not list(tmp_path.glob("x.*"))


def test_qualify_equals_a_plain_least_squares_on_the_true_arm():
    """probe.qualify against scipy's least_squares on the same objective, written here from positions."""
    from scipy.optimize import least_squares

    arm = load_arm("ccmma-4dof")
    s = read_session(PAPER)
    errors = read_truth(PAPER).errors
    d = make_design(s.hole, s.placement, s.board_positions_mm)
    moved = dataclasses.replace(arm, tool_mm=np.array([3.0, -2.0, 0.0]))

    def residuals(t):
        p = positions(dataclasses.replace(arm, tool_mm=np.array([t[0], t[1], 0.0])), s.readings, errors)
        c = np.stack([p[d.labels == g].mean(axis=0) for g in range(d.n_groups)])
        ell = np.linalg.norm(c[d.pair_a] - c[d.pair_b], axis=1) - d.pair_dist_mm
        return np.concatenate([(p - c[d.labels]).ravel(), np.sqrt(d.pair_weight) * ell])

    ref = least_squares(residuals, [3.0, -2.0], xtol=1e-14, ftol=1e-14, gtol=1e-14).x
    fit = probe.qualify(moved, errors, s.readings, s.hole, s.placement, s.board_positions_mm, 0.01)
    np.testing.assert_allclose(fit.tool_mm[:2], ref, rtol=0, atol=1e-7)
    assert fit.fixed == ("tool_z",)
    assert [r["ldia_mm"] for r in fit.ldia_after_mm] == pytest.approx(
        ldia_of(arm, errors, fit.tool_mm, s), rel=1e-9)


@pytest.fixture(scope="module")
def six_axis(tmp_path_factory):
    """The shipped 6-axis arm calibrated with its own probe (120, 0, 15) mm, then given a straight
    182.5 mm stylus. The probe and held-out sessions are of the same true arm (its error table
    written to a file), with their own poses and noise."""
    d = tmp_path_factory.mktemp("probe6")
    r = run("simulate", "--arm", "aacmm-6axis", "--errors", "random", "--seed", 21, "--poses-per-hole", 15,
            "--placement", "700,-450,0,90", "--placement", "600,-400,-300,60,25", "-o", d / "cal.h5", "-q")
    assert r.exit_code == 0, r.output
    truth = read_truth(d / "cal.h5").errors
    (d / "truth.yaml").write_text(yaml.safe_dump(
        {"errors": [dict(zip(("l", "d", "alpha", "beta", "theta"), map(float, row), strict=True)) for row in truth]}))
    r = run("calibrate", d / "cal.h5", "-o", d / "C", "-q")
    assert r.exit_code == 0, r.output
    new_tool = "0.4,-0.3,182.5"
    r = run("simulate", "--arm", "aacmm-6axis", "--errors", d / "truth.yaml", "--seed", 23, "--tool-mm", new_tool,
            "--holes", 2, "--poses-per-hole", 50, "--placement", "650,-350,-100,70", "-o", d / "p2.h5", "-q")
    assert r.exit_code == 0, r.output
    one_hole(d / "p2.h5", d / "p.h5")
    r = run("simulate", "--arm", "aacmm-6axis", "--errors", d / "truth.yaml", "--seed", 22, "--tool-mm", new_tool,
            "--poses-per-hole", 12, "--placement", "680,-420,-150,80,10", "-o", d / "held.h5", "-q")
    assert r.exit_code == 0, r.output
    r = run("probe", d / "C.yaml", d / "p.h5", "-o", d / "CP", "--json")
    assert r.exit_code == 0, r.output
    return d, json.loads(r.stdout), load_arm("aacmm-6axis"), np.array([0.4, -0.3, 182.5])


def equivalent_tool(arm, cal_errors, true_errors, true_tool, readings) -> tuple[np.ndarray, float]:
    """The truth in the calibration's own frame convention: the tip offset with which the calibrated
    arm reproduces the true tips at these poses, up to the rigid motion a distance calibration cannot
    see (scipy least squares over the offset and a rigid motion; noise-free true positions). The
    simulation's own tool is in the true last frame, whose orientation no calibration can observe
    (alpha6 and beta6 are combinations of theta6, d6, l6 and the tool)."""
    from scipy.optimize import least_squares
    from scipy.spatial.transform import Rotation

    truth = positions(dataclasses.replace(arm, tool_mm=np.asarray(true_tool, float)), readings, true_errors)

    def residuals(x):
        p = positions(dataclasses.replace(arm, tool_mm=x[:3]), readings, cal_errors)
        return (p @ Rotation.from_rotvec(x[3:6]).as_matrix().T + x[6:] - truth).ravel()

    fit = least_squares(residuals, np.concatenate([true_tool, np.zeros(6)]), xtol=1e-15, ftol=1e-15, gtol=1e-15)
    return fit.x[:3], float(np.sqrt(np.mean(fit.fun ** 2)))


def test_six_axis_probe_from_one_hole(six_axis):
    d, doc, arm, true_tool = six_axis
    pr = doc["probe"]
    assert pr["identified"] == ["tool_x", "tool_y", "tool_z"]
    got = np.array(pr["tool_mm"])
    u = np.array([pr["tool_uncertainty_mm"][k] for k in ("tool_x", "tool_y", "tool_z")])
    s = read_session(d / "p.h5")
    cal_errors = np.array([[row[f] for f in ("l", "d", "alpha", "beta", "theta")] for row in doc["errors"]])
    equivalent, rms = equivalent_tool(arm, cal_errors, read_truth(d / "p.h5").errors, true_tool, s.readings)
    print(f"\n6-axis probe: {got} mm; simulated {true_tool} (in the true last frame, off by {got - true_tool}); "
          f"in the calibration's frame {equivalent} (tips reproduced to {rms * 1e3:.2f} um RMS): off by "
          f"{got - equivalent}, u {u} mm")
    assert rms < 0.02          # the calibrated arm itself is right to the noise here (its own accuracy)
    assert np.all(np.abs(got - equivalent) <= 3 * u) and np.all(np.abs(got - equivalent) <= 0.005)
    floor = ldia_of(arm, read_truth(d / "p.h5").errors, true_tool, s)
    after = [r["after_mm"] for r in pr["ldia"]]
    print(f"L_DIA after {after} mm, with the true arm and probe {floor} mm")
    assert all(a <= 1.05 * f for a, f in zip(after, floor, strict=True))


def test_six_axis_held_out_board_session_at_the_floor(six_axis):
    d, doc, arm, true_tool = six_axis
    r = run("verify", d / "CP.yaml", d / "held.h5", "--json")
    assert r.exit_code == 0, r.output
    got = json.loads(r.stdout)["sessions"][0]["after"]["position"]["mean"]
    s = read_session(d / "held.h5")
    p = positions(dataclasses.replace(arm, tool_mm=true_tool), s.readings, read_truth(d / "held.h5").errors)
    floor = np.mean([np.linalg.norm(p[i] - p[(s.hole == s.hole[i])].mean(axis=0)) for i in range(s.n_samples)])
    print(f"held-out position mean {got:.5f} mm, floor (true arm and probe) {floor:.5f} mm")
    assert got <= 1.05 * floor


def test_sphere_gives_the_effective_tip_diameter(paper_cal, tmp_path):
    """probe --sphere: a 6 mm ball probed on two 25 mm spheres; the calibration said 0 (a needle)."""
    d = paper_cal
    r = run("simulate", "--tip-diameter-mm", 6, "--tool-mm", "20,5,0", "--artefact", "sphere",
            "--sphere-diameter-mm", 25, "--sphere-center", "800,0,0", "--sphere-center", "500,500,200",
            "--points-per-sphere", 25, "--seed", 31, "-o", tmp_path / "ball.h5", "-q")
    assert r.exit_code == 0, r.output
    attrs = read_truth(tmp_path / "ball.h5").attrs
    assert attrs["tip_diameter_mm"] == 6.0 and list(attrs["tool_mm"]) == [20.0, 5.0, 0.0]
    r = run("simulate", "--tool-mm", "20,5,0", "--holes", 4, "--poses-per-hole", 30, "--seed", 32, "-o",
            tmp_path / "p.h5", "-q")
    assert r.exit_code == 0, r.output
    r = run("probe", d / "C.yaml", tmp_path / "p.h5", "--sphere", tmp_path / "ball.h5", "-o", tmp_path / "B", "--json")
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    tip = out["probe"]["tip"]
    print(f"\ntip diameter {tip['tip_diameter_mm']:.4f} +- {tip['tip_diameter_uncertainty_mm']:.4f} mm (truth 6)")
    # the stated u counts the fit's scatter and the certificate, not the arm calibration's own error at the
    # sphere's poses (measured here: 5.959 +- 0.013 mm, 3.2 u); the bound is the arm's L_DIA floor, 0.05 mm
    assert abs(tip["tip_diameter_mm"] - 6.0) <= 0.05
    assert out["arm_config"]["tip_diameter_mm"] == tip["tip_diameter_mm"]
    # an arm that does not expand: the sphere taken at 20 °C is no approximation, and no warning says so
    assert not any("sphere session records no temperature" in w for w in out["probe"]["warnings"])
    # a board session is no sphere session
    assert_refused(run("probe", d / "C.yaml", tmp_path / "p.h5", "--sphere", tmp_path / "p.h5", "-o",
                       tmp_path / "B2"), "sphere")
