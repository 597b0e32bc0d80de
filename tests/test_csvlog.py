"""CSV angle logs: `ccmma import-csv`, read_csv_log / write_csv_log, and the refusals."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from cliutil import assert_refused, run, runner  # noqa: F401

from ccmma_cli.arm import load_arm
from ccmma_cli.csvlog import parse_csv_log, read_csv_log, write_csv_log
from ccmma_cli.errors import SessionError
from ccmma_cli.session import read_session

SAMPLES = Path(__file__).resolve().parent.parent / "sample_sessions"
PAPER = SAMPLES / "paper-table2.h5"
ARM = load_arm("ccmma-4dof")

HEADER = "hole,placement,z1,q2,q3,q4"
GOOD_ROWS = ["0,0,1.5,10.0,20.0,30.0", "0,0,1.6,11.0,21.0,31.0", "0,0,1.7,12.0,22.0,32.0",
             "1,0,2.5,40.0,50.0,60.0", "1,0,2.6,41.0,51.0,61.0", "1,0,2.7,42.0,52.0,62.0"]


def write(path: Path, *lines: str) -> Path:
    path.write_text("".join(line + "\n" for line in lines), encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def roundtrip(tmp_path_factory):
    """paper-table2 -> CSV in degrees -> import-csv -> calibrate and verify both sessions."""
    d = tmp_path_factory.mktemp("csvlog")
    original = read_session(PAPER)
    write_csv_log(d / "log.csv", original, ARM, angle_unit="deg")
    r = run("import-csv", d / "log.csv", "-o", d / "imported.h5", "--arm", "ccmma-4dof", "--angle-unit", "deg")
    assert r.exit_code == 0, r.output
    docs, reports = {}, {}
    for name, session in (("h5", PAPER), ("csv", d / "imported.h5")):
        r = run("calibrate", session, "-o", d / f"cal-{name}", "-q", "--json", "--seed", 7)
        assert r.exit_code == 0, r.output
        docs[name] = json.loads(r.stdout)
        r = run("verify", d / f"cal-{name}.yaml", session, "--json")
        assert r.exit_code == 0, r.output
        reports[name] = json.loads(r.stdout)["sessions"][0]
    return d, original, docs, reports


def test_degree_csv_imports_to_the_same_session(roundtrip):
    d, original, _, _ = roundtrip
    imported = read_session(d / "imported.h5")
    assert imported.arm_name == "ccmma-4dof"
    assert imported.units == ("mm", "deg", "deg", "deg")
    assert imported.meta["notes"] == "imported from log.csv"
    assert imported.created.endswith("+00:00")
    assert imported.n_holes == original.n_holes == 10 and imported.pitch_mm == 100.0
    np.testing.assert_array_equal(imported.readings[:, 0], original.readings[:, 0])      # mm: exact
    np.testing.assert_allclose(imported.readings[:, 1:], original.readings[:, 1:], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(imported.hole, original.hole)
    np.testing.assert_array_equal(imported.placement, original.placement)
    np.testing.assert_array_equal(imported.time_s, original.time_s)
    assert not imported.has_truth


def _figures(doc: dict) -> np.ndarray:
    out = []
    for stage in ("before", "after"):
        for kind in ("position", "length"):
            out += [doc[stage][kind][k] for k in ("max", "mean", "std")]
    return np.array(out)


def test_calibrate_and_verify_give_the_same_figures_from_csv_and_hdf5(roundtrip):
    _, _, docs, reports = roundtrip
    stats = {k: _figures(doc["stats"]) for k, doc in docs.items()}
    np.testing.assert_allclose(stats["csv"], stats["h5"], rtol=0, atol=1e-9)
    errors = {k: np.array([[row[f] for f in ("l", "d", "alpha", "beta", "theta")] for row in doc["errors"]])
              for k, doc in docs.items()}
    np.testing.assert_allclose(errors["csv"], errors["h5"], rtol=0, atol=1e-9)
    assert docs["csv"]["identified"] == docs["h5"]["identified"]
    assert docs["csv"]["stats"]["after"]["position"]["count"] == 500
    rep = {k: _figures(r) for k, r in reports.items()}
    np.testing.assert_allclose(rep["csv"], rep["h5"], rtol=0, atol=1e-9)
    np.testing.assert_allclose([r["spat_2rms"] for r in reports["csv"]["spat"]],
                               [r["spat_2rms"] for r in reports["h5"]["spat"]], rtol=0, atol=1e-9)
    # and verify agrees with calibrate on the after figures
    np.testing.assert_allclose(rep["csv"], stats["csv"], rtol=0, atol=1e-9)


def test_european_decimals_import_the_same_values(tmp_path, roundtrip):
    d = roundtrip[0]
    text = (d / "log.csv").read_text()
    (tmp_path / "eu.csv").write_text(text.replace(",", ";").replace(".", ","))
    base = read_csv_log(d / "log.csv", ARM, angle_unit="deg")
    eu = read_csv_log(tmp_path / "eu.csv", ARM, angle_unit="deg", delimiter=";", decimal=",")
    np.testing.assert_array_equal(eu.readings, base.readings)
    np.testing.assert_array_equal(eu.hole, base.hole)
    np.testing.assert_array_equal(eu.time_s, base.time_s)
    # the CLI defaults the delimiter to ';' with --decimal ,
    r = run("import-csv", tmp_path / "eu.csv", "-o", tmp_path / "eu.h5", "--arm", "ccmma-4dof",
            "--angle-unit", "deg", "--decimal", ",")
    assert r.exit_code == 0, r.output
    np.testing.assert_array_equal(read_session(tmp_path / "eu.h5").readings, read_session(d / "imported.h5").readings)


def test_radian_log_without_placement_holes_default_and_options(tmp_path):
    log = write(tmp_path / "r.csv", "q4,q3,q2,z1,hole", *[f"{0.1 * k},0.2,-0.3,{k},{k // 3}" for k in range(9)])
    s = read_csv_log(log, ARM)
    assert s.units == ("mm", "rad", "rad", "rad") and s.n_holes == 3
    np.testing.assert_array_equal(s.readings[:, 0], np.arange(9.0))               # columns in chain order
    np.testing.assert_array_equal(s.readings[:, 3], 0.1 * np.arange(9))
    np.testing.assert_array_equal(s.placement, np.zeros(9))
    np.testing.assert_array_equal(s.board_positions_mm[:, 0], [0.0, 100.0, 200.0])
    r = run("import-csv", log, "-o", tmp_path / "r.h5", "--arm", "ccmma-4dof", "--holes", 10, "--pitch-mm", 50)
    assert r.exit_code == 0, r.output
    s = read_session(tmp_path / "r.h5")
    assert s.n_holes == 10 and s.pitch_mm == 50.0 and s.units == ("mm", "rad", "rad", "rad")
    assert_refused(run("import-csv", log, "-o", tmp_path / "r.h5", "--arm", "ccmma-4dof"), "exists", "--force")
    r = run("import-csv", log, "-o", tmp_path / "r.h5", "--arm", "ccmma-4dof", "--force")
    assert r.exit_code == 0, r.output
    assert_refused(run("import-csv", log, "-o", tmp_path / "x.h5", "--arm", "ccmma-4dof", "--holes", 2),
                   "row 7 (line 8)", "column 'hole'", "0..1")
    # one-hole log: the board still has two holes, but too few samples per hole are refused
    single = write(tmp_path / "one.csv", "hole,z1,q2,q3,q4", "0,1,0.1,0.2,0.3", "0,2,0.1,0.2,0.3", "0,3,0.1,0.2,0.3")
    assert read_csv_log(single, ARM).n_holes == 2
    assert_refused(run("import-csv", write(tmp_path / "few.csv", "hole,z1,q2,q3,q4", "0,1,0.1,0.2,0.3"),
                       "-o", tmp_path / "x.h5", "--arm", "ccmma-4dof"), "at least 3 samples per hole")
    assert not (tmp_path / "x.h5").exists()


def test_hole_is_optional_only_when_asked(tmp_path):
    log = write(tmp_path / "nohole.csv", "z1,q2,q3,q4", "1,0.1,0.2,0.3")
    parsed = parse_csv_log(log, ARM, require_hole=False)
    assert parsed.hole is None and parsed.placement is None and parsed.time_s is None
    assert read_csv_log(log, ARM, require_hole=False).hole is None
    with pytest.raises(SessionError, match="missing column"):
        read_csv_log(log, ARM)


@pytest.mark.parametrize("name,lines,options,fragments", [
    ("missing column", [HEADER.replace(",q3", ""), "0,0,1.5,10.0,30.0"], [],
     ["missing column(s) 'q3'", "line 1"]),
    ("missing hole", ["placement,z1,q2,q3,q4", "0,1.5,10.0,20.0,30.0"], [], ["missing column(s) 'hole'"]),
    ("duplicated column", [HEADER + ",q2", GOOD_ROWS[0] + ",1.0"], [],
     ["column 'q2' appears twice", "columns 4 and 7"]),
    ("unknown column", [HEADER + ",temperature", GOOD_ROWS[0] + ",21.5"], [], ["unknown column 'temperature'",
                                                                              "column 7", "z1, q2, q3, q4"]),
    ("unknown near miss", [HEADER.replace("q3", "Q3"), GOOD_ROWS[0]], [], ["unknown column 'Q3'", "did you mean 'q3'"]),
    ("non-numeric cell", [HEADER, *GOOD_ROWS[:2], "0,0,1.7,12.0,abc,32.0"], [],
     ["row 3 (line 4)", "column 'q3'", "'abc'"]),
    ("markup-like cell", [HEADER, "0,0,[/],11.0,21.0,31.0"], [], ["row 1 (line 2)", "column 'z1'", "'[/]'"]),
    ("empty cell", [HEADER, GOOD_ROWS[0], "0,0,1.6,,21.0,31.0"], [], ["row 2 (line 3)", "column 'q2'", "empty cell"]),
    ("non-integer hole", [HEADER, GOOD_ROWS[0], "1.5,0,1.6,11.0,21.0,31.0"], [],
     ["row 2 (line 3)", "column 'hole'", "integer", "'1.5'"]),
    ("negative placement", [HEADER, "0,-1,1.6,11.0,21.0,31.0"], [], ["row 1 (line 2)", "column 'placement'"]),
    ("nan", [HEADER, GOOD_ROWS[0], "0,0,NaN,11.0,21.0,31.0"], [], ["row 2 (line 3)", "column 'z1'", "finite"]),
    ("inf", [HEADER, "0,0,1.6,11.0,-inf,31.0"], [], ["row 1 (line 2)", "column 'q3'", "finite"]),
    ("overflow", [HEADER, "0,0,1e999,11.0,21.0,31.0"], [], ["row 1 (line 2)", "column 'z1'", "finite"]),
    ("short row", [HEADER, GOOD_ROWS[0], "0,0,1.6,11.0"], [], ["row 2 (line 3)", "expected 6 cells", "found 4"]),
    ("comma decimals", [HEADER, '0,0,"1,6",11.0,21.0,31.0'], [], ["column 'z1'", "--decimal ,"]),
    ("header only", [HEADER], [], ["only a header"]),
    ("no header", GOOD_ROWS, [], ["line 1", "header", "found numbers"]),
    ("empty file", [], [], ["the file is empty"]),
    ("delimiter equals decimal", [HEADER, *GOOD_ROWS], ["--decimal", ",", "--delimiter", ","],
     ["delimiter and the decimal mark are both ','"]),
    ("degrees as radians", [HEADER, *GOOD_ROWS], ["--angle-unit", "rad"], ["column 'q2'", "--angle-unit deg"]),
])
def test_refusals_name_file_row_line_and_column(tmp_path, name, lines, options, fragments):
    log = write(tmp_path / "bad.csv", *lines) if lines else tmp_path / "bad.csv"
    if not lines:
        log.write_bytes(b"")
    args = ["import-csv", log, "-o", tmp_path / "s.h5", "--arm", "ccmma-4dof"]
    if "--angle-unit" not in options:
        args += ["--angle-unit", "deg"]
    assert_refused(run(*args, *options), "bad.csv", *fragments)
    assert not (tmp_path / "s.h5").exists()


def test_the_good_rows_do_import_and_missing_files_are_refused(tmp_path):
    log = write(tmp_path / "good.csv", HEADER, *GOOD_ROWS, "")
    r = run("import-csv", log, "-o", tmp_path / "s.h5", "--arm", "ccmma-4dof", "--angle-unit", "deg")
    assert r.exit_code == 0, r.output
    s = read_session(tmp_path / "s.h5")
    np.testing.assert_allclose(s.readings[0], [1.5, *np.deg2rad([10.0, 20.0, 30.0])], rtol=0, atol=1e-15)
    assert_refused(run("import-csv", tmp_path / "missing.csv", "-o", tmp_path / "m.h5", "--arm", "ccmma-4dof"),
                   "missing.csv", "does not exist")
    assert_refused(run("import-csv", log, "-o", tmp_path / "m.h5", "--arm", "no-such-arm"), "no-such-arm")
    assert_refused(run("import-csv", log, "-o", tmp_path / "m.h5", "--arm", "ccmma-4dof", "--angle-unit", "grad"),
                   "--angle-unit")
    with pytest.raises(SessionError, match="delimiter"):
        read_csv_log(log, ARM, delimiter=",", decimal=",")
