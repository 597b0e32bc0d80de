"""Issue 4: verify and regress."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from cliutil import assert_refused
from typer.testing import CliRunner

from ccmma_cli.arm import load_arm
from ccmma_cli.cli import app
from ccmma_cli.kinematics import positions
from ccmma_cli.objective import Objective
from ccmma_cli.session import read_truth, write_session
from ccmma_cli.simulate import Placement, simulate_session

SAMPLES = Path(__file__).resolve().parent.parent / "sample_sessions"
PAPER = SAMPLES / "paper-table2.h5"
runner = CliRunner()


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory):
    d = tmp_path_factory.mktemp("verify")
    r = run("calibrate", PAPER, "-o", d / "cal", "-q")
    assert r.exit_code == 0, r.output
    arm = load_arm("ccmma-4dof")
    held, truth = simulate_session(arm, read_truth(PAPER).errors, [Placement(600, -400, 150, 80)],
                                   poses_per_hole=50, seed=102)
    write_session(d / "held.h5", held, truth)
    return d


def independent_stats(readings, hole, placement, board, arm, errors):
    """MODEL.md §6 from scratch: positions, per-(placement, hole) means, every same-placement pair."""
    p = positions(arm, readings, errors)
    pos_err, cents = np.empty(len(p)), {}
    for key in {(int(a), int(b)) for a, b in zip(placement, hole, strict=True)}:
        m = (placement == key[0]) & (hole == key[1])
        cents[key] = p[m].mean(axis=0)
        pos_err[m] = np.linalg.norm(p[m] - cents[key], axis=1)
    keys = sorted(cents)
    lens = [abs(np.linalg.norm(cents[a] - cents[b]) - np.linalg.norm(board[a[1]] - board[b[1]]))
            for i, a in enumerate(keys) for b in keys[i + 1:] if a[0] == b[0]]
    return pos_err, np.array(lens)


def test_verify_held_out_session_matches_truth_floor_and_independent_numbers(calibrated):
    r = run("verify", calibrated / "cal.yaml", calibrated / "held.h5", "--json")
    assert r.exit_code == 0, r.output
    rep = json.loads(r.stdout)["sessions"][0]
    from ccmma_cli.session import read_session
    held = read_session(calibrated / "held.h5")
    arm = load_arm("ccmma-4dof")
    cal = yaml.safe_load((calibrated / "cal.yaml").read_text())
    errors = np.array([[row[f] for f in ("l", "d", "alpha", "beta", "theta")] for row in cal["errors"]])
    pos_err, lens = independent_stats(held.readings, held.hole, held.placement, held.board_positions_mm, arm, errors)
    a = rep["after"]
    assert a["position"]["count"] == pos_err.size and a["length"]["count"] == lens.size == 45
    np.testing.assert_allclose([a["position"]["max"], a["position"]["mean"], a["position"]["std"]],
                               [pos_err.max(), pos_err.mean(), pos_err.std()], rtol=1e-9)
    np.testing.assert_allclose([a["length"]["max"], a["length"]["mean"], a["length"]["std"]],
                               [lens.max(), lens.mean(), lens.std()], rtol=1e-9)
    floor = Objective.from_session(arm, held).stats(read_truth(calibrated / "held.h5").errors)
    assert a["position"]["mean"] <= 1.10 * floor.position.mean_mm
    assert a["length"]["max"] <= 1.10 * floor.length.max_mm
    # SPAT: 2·RMS with n - 1, from scratch for hole 0
    m = held.hole == 0
    p = positions(arm, held.readings[m], errors)
    spat0 = 2 * np.sqrt(np.sum(np.linalg.norm(p - p.mean(axis=0), axis=1) ** 2) / (m.sum() - 1))
    assert rep["spat"][0]["hole"] == 0
    np.testing.assert_allclose(rep["spat"][0]["spat_2rms"], spat0, rtol=1e-9)
    np.testing.assert_allclose(rep["spat"][0]["spread_z"], (p[:, 2].max() - p[:, 2].min()) / 2, rtol=1e-9)
    by_d = {row["nominal_mm"]: row for row in rep["length_by_distance"]}
    assert sorted(by_d) == [100.0 * k for k in range(1, 10)] and by_d[900.0]["count"] == 1


def test_perturbed_calibration_fails_with_exit_1_naming_the_metric(calibrated):
    good = run("verify", calibrated / "cal.yaml", calibrated / "held.h5", "--max-position-mean", 0.035,
               "--max-length-max", 0.02)
    assert good.exit_code == 0, good.output
    doc = yaml.safe_load((calibrated / "cal.yaml").read_text())
    doc["errors"][2]["l"] += 0.2
    (calibrated / "bad.yaml").write_text(yaml.safe_dump(doc))
    r = run("verify", calibrated / "bad.yaml", calibrated / "held.h5", "--max-position-mean", 0.035,
            "--max-length-max", 0.02)
    assert r.exit_code == 1, r.output
    text = " ".join(r.output.split())
    assert "FAIL" in text and "held.h5" in text and "--max-" in text
    assert re.search(r"FAIL (position_mean|length_max)", text)


def test_verify_without_a_session_uses_the_fitted_one_and_warns_if_it_changed(calibrated, tmp_path):
    r = run("verify", calibrated / "cal.yaml", "--json")
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["sessions"][0]["session"] == str(PAPER.resolve())
    # a copy of the calibration that points at a session that has changed since
    copy = tmp_path / "s.h5"
    shutil.copy(PAPER, copy)
    doc = yaml.safe_load((calibrated / "cal.yaml").read_text())
    doc["session"]["path"] = str(copy)
    doc["session"]["sha256"] = "0" * 64
    (tmp_path / "c.yaml").write_text(yaml.safe_dump(doc))
    r = run("verify", tmp_path / "c.yaml")
    assert r.exit_code == 0 and "changed" in r.output
    copy.unlink()
    r = run("verify", tmp_path / "c.yaml")
    assert r.exit_code == 2 and "session.path" in r.output


def test_verify_refuses_another_arms_session_and_bad_specs(calibrated, tmp_path):
    r = run("verify", calibrated / "cal.yaml", SAMPLES / "compact-two-placements.h5")
    assert r.exit_code == 2 and "compact-4dof" in " ".join(r.output.split())
    spec = tmp_path / "spec.yaml"
    spec.write_text("format: ccmma-thresholds\nformat_version: 1\nmax_position_mean: 0.001\n")
    r = run("verify", calibrated / "cal.yaml", calibrated / "held.h5", "--spec", spec)
    assert r.exit_code == 1 and "position_mean" in r.output
    spec.write_text("format: ccmma-thresholds\nformat_version: 1\nmax_position_meen: 0.001\n")
    r = run("verify", calibrated / "cal.yaml", "--spec", spec)
    assert r.exit_code == 2 and "max_position_meen" in r.output
    (tmp_path / "junk.yaml").write_text("format: something\n")
    r = run("verify", tmp_path / "junk.yaml")
    assert r.exit_code == 2 and "ccmma-calibration" in r.output


def _numbers(line: str) -> list[float]:
    return [float(x) for x in re.findall(r"-?\d+\.\d+", line)]


def test_json_numbers_equal_the_printed_tables(calibrated):
    printed = run("verify", calibrated / "cal.yaml", calibrated / "held.h5").output
    rep = json.loads(run("verify", calibrated / "cal.yaml", calibrated / "held.h5", "--json").stdout)["sessions"][0]
    rows = {line.split()[1]: _numbers(line) for line in printed.splitlines()
            if line.strip().startswith("│") and line.split()[1] in ("max", "mean", "std")}
    for key in ("max", "mean", "std"):
        expect = [rep[s][k][key] for k in ("position", "length") for s in ("before", "after")]
        assert rows[key] == [round(v, 4) for v in expect], key
    spat_lines = [_numbers(line) for line in printed.splitlines() if re.match(r"^│\s+0 │\s+\d+ │\s+50 │", line)]
    assert len(spat_lines) == 10
    assert [ln[0] for ln in spat_lines] == [round(r["spat_2rms"], 4) for r in rep["spat"]]


def test_regress_passes_and_fails_when_a_golden_value_is_edited(tmp_path):
    for f in ("paper-table2.h5", "paper-table2.expected.yaml"):
        shutil.copy(SAMPLES / f, tmp_path / f)
    r = run("regress", tmp_path, "-q", "--json")
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["passed"] is True
    golden = yaml.safe_load((tmp_path / "paper-table2.expected.yaml").read_text())
    spec = golden["values"]["after.position.mean"]
    spec["value"] = spec["value"] * (1 + 3 * spec["rtol"]) + 3 * spec["atol"]
    (tmp_path / "paper-table2.expected.yaml").write_text(yaml.safe_dump(golden, sort_keys=False))
    r = run("regress", tmp_path, "-q")
    assert r.exit_code == 1
    assert "after.position.mean" in r.output and "FAIL" in r.output
    # inside its tolerance, an edit passes: the comparison is not bitwise
    spec["value"] = spec["value"] / (1 + 3 * spec["rtol"]) - 3 * spec["atol"]
    spec["value"] *= 1 + 0.5 * spec["rtol"]
    (tmp_path / "paper-table2.expected.yaml").write_text(yaml.safe_dump(golden, sort_keys=False))
    assert run("regress", tmp_path, "-q").exit_code == 0
    # --update rewrites it, keeping the tolerances
    assert run("regress", tmp_path, "-q", "--update").exit_code == 0
    assert run("regress", tmp_path, "-q").exit_code == 0


def test_regress_without_golden_files_is_an_error(tmp_path):
    shutil.copy(PAPER, tmp_path / "s.h5")
    r = run("regress", tmp_path, "-q")
    assert r.exit_code == 2 and "golden" in r.output


def test_verify_refuses_a_pair_whose_yaml_and_h5_disagree(tmp_path):
    r = run("calibrate", PAPER, "-o", tmp_path / "a", "-q", "--seed", "1")
    assert r.exit_code == 0
    r = run("verify", tmp_path / "a.yaml")
    assert r.exit_code == 0 and "different calibrations" not in r.output
    # what a SIGKILL between the two renames of a second calibration would leave: a new .h5
    assert run("calibrate", PAPER, "-o", tmp_path / "b", "-q", "--seed", "2", "--no-polish").exit_code == 0
    shutil.copy(tmp_path / "b.h5", tmp_path / "a.h5")
    assert_refused(run("verify", tmp_path / "a.yaml"), "hold different calibrations")
