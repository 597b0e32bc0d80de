"""Samples written twice (a log concatenated with itself, the same log reordered or converted and
saved again) and degree columns that hold radians: the CSV review's findings 1-3. Within one file
they are warned about; a second file that repeats an earlier one is refused."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import yaml
from cliutil import assert_refused, run

from ccmma_cli import _kernels, reference
from ccmma_cli.errors import SessionError
from ccmma_cli.session import (
    read_session,
    refuse_repeated_files,
    repeated_count,
    sample_keys,
    session_reading_warnings,
    write_session,
)

ROOT = Path(__file__).resolve().parent.parent
SAMPLES = ROOT / "sample_sessions"
PAPER = SAMPLES / "paper-table2.h5"


def _with_rows(session, idx):
    """The session's samples `idx` (in that order, repeats allowed), time column dropped."""
    return dataclasses.replace(session, readings=session.readings[idx], hole=session.hole[idx],
                               placement=session.placement[idx], time_s=None)


@pytest.mark.parametrize("J", [1, 4, 7])
def test_sample_keys_kernel_matches_its_twin(J):
    rng = np.random.default_rng(J)
    r = rng.normal(0.0, 300.0, (2000, J))
    r[::7] = np.round(r[::7], 2) + 0.005  # values on and next to the steps' edges
    r[3, 0] = -0.0
    r[4] = 1e12 * np.sign(r[4])
    group = rng.integers(0, 12, 2000)
    scale = np.where(np.arange(J) % 2 == 0, 1e4, 1e2)       # per column: a rad step, a mm step
    out = np.empty(2000, dtype=np.uint64)
    _kernels.sample_keys(r, group, scale, out)
    np.testing.assert_array_equal(out, reference.sample_keys(r, group, scale))


def test_the_numpy_keys_of_small_sessions_are_the_kernels(monkeypatch):
    """sample_keys computes small sessions in numpy while numba is not loaded (inspect): the keys
    must be the kernel's, or a file read one way would not match its copy read the other."""
    from ccmma_cli import session as session_mod
    s = read_session(PAPER)
    monkeypatch.setattr(session_mod, "KEYS_KERNEL_SAMPLES", 0)
    kernel = sample_keys(s.readings, s.hole, s.units)
    monkeypatch.setattr(session_mod, "KEYS_KERNEL_SAMPLES", 10 ** 9)
    monkeypatch.delitem(__import__("sys").modules, "numba")
    np.testing.assert_array_equal(sample_keys(s.readings, s.hole, s.units), kernel)


def test_sample_keys_match_the_same_samples_in_any_order_and_unit_only():
    s = read_session(PAPER)
    keys = sample_keys(s.readings, s.hole, s.units)
    assert repeated_count(keys) == 0
    perm = np.random.default_rng(0).permutation(s.n_samples)
    np.testing.assert_array_equal(sample_keys(s.readings[perm], s.hole[perm], s.units), keys[perm])
    # to degrees and back: the readings move by ~1e-16 relative, the keys do not
    back = np.deg2rad(np.rad2deg(s.readings))
    assert not np.array_equal(back, s.readings)
    np.testing.assert_array_equal(sample_keys(back, s.hole, s.units), keys)
    # written at 4 decimals of a degree and 3 of a mm: all but the few values next to a step's edge
    rounded = np.column_stack([np.round(s.readings[:, 0], 3), np.deg2rad(np.round(np.rad2deg(s.readings[:, 1:]), 4))])
    assert np.isin(sample_keys(rounded, s.hole, s.units), keys).mean() > 0.75
    # a pose 1e-3 rad (0.06 deg) away in one joint, or another hole, is another sample
    moved = s.readings.copy()
    moved[:, 2] += 1e-3
    assert not np.isin(sample_keys(moved, s.hole, s.units), keys).any()
    assert not np.isin(sample_keys(s.readings, s.hole + 1, s.units), keys).any()


def test_no_sample_session_warns_of_repeats_or_radians():
    for path in sorted(SAMPLES.glob("*.h5")):
        assert session_reading_warnings(read_session(path)) == [], path


def test_a_log_written_twice_is_warned_about_by_calibrate_and_inspect(tmp_path):
    s = read_session(PAPER)
    twice = write_session(tmp_path / "twice.h5", _with_rows(s, np.r_[np.arange(s.n_samples), np.arange(s.n_samples)]))
    r = run("inspect", twice)
    assert r.exit_code == 0, r.output
    text = " ".join(r.output.split())
    assert f"{s.n_samples} of the {2 * s.n_samples} samples (50%) repeat another sample of the same hole" in text
    assert "then remove the repeated rows" in text
    r = run("calibrate", twice, "-o", tmp_path / "C", "-q")
    assert r.exit_code == 0, r.output
    doc = yaml.safe_load((tmp_path / "C.yaml").read_text())
    assert any("repeat another sample" in w for w in doc["warnings"]), doc["warnings"]
    # applied to its own session, and inspected, the calibration says it once
    for args in (("verify", tmp_path / "C.yaml", "-q"), ("inspect", tmp_path / "C.yaml")):
        r = run(*args)
        assert r.exit_code == 0, r.output
        assert " ".join(r.output.split()).count("repeat another sample of the same hole") == 1, (args, r.output)
    # the session as recorded: no such warning
    assert run("calibrate", PAPER, "-o", tmp_path / "D", "-q").exit_code == 0
    assert not any("repeat" in w for w in yaml.safe_load((tmp_path / "D.yaml").read_text())["warnings"])
    # a calibration applied to a session written twice says so too (verify's statistics count it twice)
    r = run("verify", tmp_path / "D.yaml", twice, "-q")
    assert r.exit_code == 0, r.output
    assert "samples (50%) repeat another sample of the same hole" in " ".join(r.output.split())
    assert "repeat another" not in run("verify", tmp_path / "D.yaml", PAPER, "-q").output


def test_a_second_file_with_the_same_samples_reordered_or_in_degrees_is_refused(tmp_path):
    s = read_session(PAPER)
    perm = np.random.default_rng(1).permutation(s.n_samples)
    reordered = write_session(tmp_path / "reordered.h5", _with_rows(s, perm))
    degrees = write_session(tmp_path / "degrees.h5", _with_rows(s, np.arange(s.n_samples)), angle_unit="deg")
    for other in (reordered, degrees):
        assert read_session(other).content_sha256 != s.content_sha256    # what the content hash missed
        assert_refused(run("calibrate", PAPER, other, "-o", tmp_path / "X", "-q"),
                       f"{s.n_samples} of this file's {s.n_samples} samples repeat samples of", "counted twice")
    # half of a file is the same measurement given twice; a few shared samples are not refused
    half = write_session(tmp_path / "half.h5", _with_rows(s, np.arange(s.n_samples // 2)))
    with pytest.raises(SessionError, match="repeat samples of"):
        refuse_repeated_files([s, read_session(half)])
    other = read_session(SAMPLES / "paper-two-placements.h5")
    few = np.r_[np.arange(60), s.n_samples + np.arange(other.n_samples)]
    both = dataclasses.replace(other, readings=np.vstack([s.readings, other.readings])[few],
                               hole=np.r_[s.hole, other.hole][few], placement=np.r_[s.placement, other.placement][few],
                               time_s=None, arm_temperature_C=None)
    few_path = write_session(tmp_path / "few.h5", both)
    refuse_repeated_files([s, read_session(few_path)])
    # nor warned of as repeats within a file: neither file repeats its own samples (the warning
    # was computed on the pooled session, where 60 of 1360 samples were "repeats")
    r = run("calibrate", PAPER, few_path, "-o", tmp_path / "P", "-q")
    assert r.exit_code in (0, 1), r.output
    assert not any("repeat another sample" in w for w in yaml.safe_load((tmp_path / "P.yaml").read_text())["warnings"])


def test_radians_declared_as_degrees_are_warned_about(tmp_path):
    s = read_session(PAPER)
    # the readings in radians, written into a file that says degrees: every angle / 57.3
    as_deg = dataclasses.replace(s, readings=np.column_stack([s.readings[:, 0], np.deg2rad(s.readings[:, 1:])]))
    path = write_session(tmp_path / "deg.h5", as_deg, angle_unit="deg")
    assert read_session(path).units[1:] == ("deg", "deg", "deg")
    r = run("inspect", path)
    assert r.exit_code == 0, r.output
    assert "radians declared as degrees look like this" in " ".join(r.output.split())
    # the same arm's readings truly in degrees: no warning
    proper = write_session(tmp_path / "proper.h5", s, angle_unit="deg")
    assert session_reading_warnings(read_session(proper)) == []


def test_measure_warns_of_a_radian_log_read_as_degrees(tmp_path):
    """CSV review, finding 3: `measure --angle-unit deg` on a radian log put every point ~1 m off,
    exit 0 and no warning (the tiny angles lie inside the calibrated range)."""
    from ccmma_cli.arm import load_arm
    from ccmma_cli.csvlog import write_csv_log
    assert run("calibrate", PAPER, "-o", tmp_path / "C", "-q").exit_code == 0
    log = tmp_path / "log.csv"
    write_csv_log(log, read_session(PAPER), load_arm("ccmma-4dof"), angle_unit="rad")
    r = run("measure", tmp_path / "C.yaml", log, "-o", tmp_path / "wrong.csv", "--angle-unit", "deg")
    assert r.exit_code == 0, r.output
    assert "radians declared as degrees look like this" in " ".join(r.output.split())
    r = run("measure", tmp_path / "C.yaml", log, "-o", tmp_path / "right.csv", "--angle-unit", "rad")
    assert r.exit_code == 0 and "radians declared" not in r.output, r.output


def test_a_log_exported_at_4_decimals_of_a_degree_given_with_the_original_is_refused(tmp_path):
    """Second review, finding 1: a grid of 1e-6 missed the same log exported as people export it
    (degrees at 4 decimals, mm at 3) and imported again; it was calibrated with the original, every
    uncertainty sqrt(2) too small."""
    s = read_session(PAPER)
    log = tmp_path / "export.csv"
    rows = ["hole,placement,z1,q2,q3,q4"] + [
        f"{h},{p},{r[0]:.3f},{np.rad2deg(r[1]):.4f},{np.rad2deg(r[2]):.4f},{np.rad2deg(r[3]):.4f}"
        for h, p, r in zip(s.hole, s.placement, s.readings, strict=True)]
    log.write_text("\n".join(rows) + "\n")
    r = run("import-csv", log, "-o", tmp_path / "again.h5", "--arm", "ccmma-4dof", "--angle-unit", "deg", "-q")
    assert r.exit_code == 0, r.output
    assert_refused(run("calibrate", PAPER, tmp_path / "again.h5", "-o", tmp_path / "X", "-q"),
                   "samples repeat samples of", "counted twice")
