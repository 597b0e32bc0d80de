"""Several session files as one calibration: `ccmma calibrate A.h5 B.h5 -o NAME`."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import yaml
from cliutil import assert_refused, run

from ccmma_cli.design import make_design
from ccmma_cli.session import pool_sessions, read_session, write_session

ROOT = Path(__file__).resolve().parent.parent
TWO = ROOT / "sample_sessions" / "paper-two-placements.h5"
FIELDS = ("l", "d", "alpha", "beta", "theta")


def split_by_placement(src: Path, folder: Path) -> list[Path]:
    s = read_session(src)
    out = []
    for p in np.unique(s.placement):
        m = s.placement == p
        path = folder / f"part{p}.h5"
        write_session(path, dataclasses.replace(s, readings=s.readings[m], hole=s.hole[m],
                                                placement=np.zeros(int(m.sum()), np.int64),
                                                time_s=None if s.time_s is None else s.time_s[m]))
        out.append(path)
    return out


def errors_of(path: Path) -> np.ndarray:
    doc = yaml.safe_load(path.read_text())
    return np.array([[row[f] for f in FIELDS] for row in doc["errors"]])


def test_two_files_of_one_placement_each_equal_one_file_of_both(tmp_path):
    parts = split_by_placement(TWO, tmp_path)
    assert run("calibrate", TWO, "-o", tmp_path / "one", "-q").exit_code == 0
    r = run("calibrate", *parts, "-o", tmp_path / "two", "-q", "--json")
    assert r.exit_code == 0, r.output
    a, b = errors_of(tmp_path / "one.yaml"), errors_of(tmp_path / "two.yaml")
    np.testing.assert_allclose(b, a, rtol=1e-9, atol=1e-15)
    files = json.loads(r.stdout)["session"]["files"]
    assert [f["path"] for f in files] == [str(p.resolve()) for p in parts]
    assert [f["placements"] for f in files] == [[0], [1]] and [f["samples"] for f in files] == [400, 400]
    assert all(f["sha256"] == read_session(p).sha256 for f, p in zip(files, parts, strict=True))
    # verify without a session finds both files again
    r = run("verify", tmp_path / "two.yaml", "--json")
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["sessions"][0]["samples"] == 800


def test_with_temperatures_two_files_equal_one_file_of_both(tmp_path):
    """Each file's board temperature and arm temperatures go with its placements: the pooled
    calibration of an expanding arm is the one of a single file holding both (to 1e-9)."""
    s = read_session(TWO)
    rng = np.random.default_rng(0)
    warm = dataclasses.replace(s, board_cte_per_K=11.5e-6, board_temperature_C=np.array([20.6, 19.7]),
                               arm_temperature_C=rng.uniform(19.5, 20.5, (s.n_samples, 4)))
    write_session(tmp_path / "both.h5", warm)
    parts = []
    for p in (0, 1):
        m = s.placement == p
        path = tmp_path / f"warm{p}.h5"
        write_session(path, dataclasses.replace(warm, readings=s.readings[m], hole=s.hole[m],
                                                placement=np.zeros(int(m.sum()), np.int64), time_s=None,
                                                board_temperature_C=warm.board_temperature_C[[p]],
                                                arm_temperature_C=warm.arm_temperature_C[m]))
        parts.append(path)
    doc = yaml.safe_load((ROOT / "configs" / "ccmma-4dof.yaml").read_text())
    for jd in doc["joints"]:
        jd["cte_per_K"] = 23e-6
    (tmp_path / "alu.yaml").write_text(yaml.safe_dump(doc))
    assert run("calibrate", tmp_path / "both.h5", "--arm", tmp_path / "alu.yaml", "-o", tmp_path / "one",
               "-q").exit_code == 0
    r = run("calibrate", *parts, "--arm", tmp_path / "alu.yaml", "-o", tmp_path / "two", "-q", "--json")
    assert r.exit_code == 0, r.output
    np.testing.assert_allclose(errors_of(tmp_path / "two.yaml"), errors_of(tmp_path / "one.yaml"), rtol=1e-9,
                               atol=1e-15)
    one, two = (yaml.safe_load((tmp_path / f"{n}.yaml").read_text())["thermal"] for n in ("one", "two"))
    board_um = one["corrections"]["board_um"]
    assert one == two and one["applied"] and board_um["0"] > 0 > board_um["1"]
    # and the corrections did matter: without them the errors differ
    assert run("calibrate", *parts, "--arm", tmp_path / "alu.yaml", "-o", tmp_path / "nt", "-q",
               "--no-thermal").exit_code in (0, 1)
    assert np.max(np.abs(errors_of(tmp_path / "nt.yaml") - errors_of(tmp_path / "two.yaml"))) > 1e-4


def test_each_file_keeps_its_own_board(tmp_path):
    """A second file on a board of another pitch: its distances are its own board's."""
    s = read_session(TWO)
    m = s.placement == 1
    other = dataclasses.replace(s, readings=s.readings[m], hole=s.hole[m], placement=np.zeros(int(m.sum()), np.int64),
                                pitch_mm=50.0, board_positions_mm=s.board_positions_mm / 2, time_s=None)
    first = dataclasses.replace(s, readings=s.readings[~m], hole=s.hole[~m], placement=s.placement[~m], time_s=None)
    pooled = pool_sessions([first, other])
    d = make_design(pooled.hole, pooled.placement, pooled.design_board)
    for a, b, dist in zip(d.pair_a, d.pair_b, d.pair_dist_mm, strict=True):
        pitch = 100.0 if d.group_placement[a] == 0 else 50.0
        assert d.group_placement[a] == d.group_placement[b]
        assert dist == abs(d.group_hole[a] - d.group_hole[b]) * pitch


def test_refusals(tmp_path):
    parts = split_by_placement(TWO, tmp_path)
    r = run("calibrate", *parts)
    assert r.exit_code == 2 and "-o" in r.output and "more than one session" in " ".join(r.output.split())
    assert_refused(run("calibrate", parts[0], ROOT / "sample_sessions" / "compact-two-placements.h5", "-o",
                       tmp_path / "x"), "different arms")
    assert not list(tmp_path.glob("x.*"))
