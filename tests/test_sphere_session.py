"""Issue 16: sphere artefact sessions and the arm's tip_diameter_mm, refused through the CLI."""

from __future__ import annotations

import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
import yaml
from cliutil import assert_refused, run

from ccmma_cli.arm import load_arm
from ccmma_cli.artefact import simulate_sphere_session
from ccmma_cli.session import write_session


@pytest.fixture(scope="module")
def sphere(tmp_path_factory):
    d = tmp_path_factory.mktemp("sphere")
    s, t = simulate_sphere_session(load_arm("ccmma-4dof"), np.zeros((4, 5)), [[800, 0, 0], [600, 300, 0]],
                                   diameter_mm=25.0, points_per_sphere=8, u95_mm=0.001, seed=1)
    write_session(d / "s.h5", s, t)
    return d / "s.h5"


def _edited(src: Path, dst: Path, edit) -> Path:
    shutil.copy(src, dst)
    with h5py.File(dst, "r+") as f:
        edit(f)
    return dst


def _set_attr(path, key, value):
    def edit(f):
        obj = f[path]
        if key in obj.attrs:
            del obj.attrs[key]
        if value is not None:
            obj.attrs[key] = value
    return edit


def _replace(name, data):
    def edit(f):
        del f[name]
        f.create_dataset(name, data=data)
    return edit


SESSION_REFUSALS = [
    (_set_attr("/", "artefact", "ball-bar"), ["/ attr artefact", "board, sphere"]),
    (lambda f: f.__delitem__("sphere"), ["/sphere", "diameter_mm"]),
    (_set_attr("/sphere", "diameter_mm", -25.0), ["/sphere attr diameter_mm", "> 0"]),
    (_set_attr("/sphere", "diameter_mm", "25 mm"), ["/sphere attr diameter_mm", "expected a finite number"]),
    (_set_attr("/sphere", "u95_mm", None), ["/sphere attr u95_mm", "found nothing"]),
    (_set_attr("/sphere", "u95_mm", -0.001), ["/sphere attr u95_mm", ">= 0"]),
    (_replace("sphere_index", np.array([0] * 4 + [1] * 12, dtype=np.int32)), ["/sphere_index", "at least 5",
                                                                               "sphere 0"]),
    (_replace("sphere_index", np.zeros(3, dtype=np.int32)), ["/sphere_index", "shape"]),
    (_replace("sphere_index", np.zeros(16, dtype=np.float64)), ["/sphere_index", "integer"]),
    (_replace("sphere_index", np.full(16, -1, dtype=np.int32)), ["/sphere_index", "from 0"]),
    (lambda f: f.create_dataset("hole", data=np.zeros(16, np.int32)), ["/hole", "no board data"]),
    (lambda f: f.create_dataset("placement", data=np.zeros(16, np.int32)), ["/placement", "no board data"]),
    (lambda f: f.create_group("board"), ["/board", "no board data"]),
]


@pytest.mark.parametrize("edit,fragments", SESSION_REFUSALS)
def test_sphere_session_refusals_through_inspect(sphere, tmp_path, edit, fragments):
    bad = _edited(sphere, tmp_path / "bad.h5", edit)
    assert_refused(run("inspect", bad), "bad.h5", *fragments)


def test_a_board_session_is_unchanged_and_has_no_sphere(tmp_path):
    r = run("simulate", "-o", tmp_path / "b.h5", "--holes", 3, "--poses-per-hole", 4, "-q")
    assert r.exit_code == 0, r.output
    with h5py.File(tmp_path / "b.h5") as f:
        assert "artefact" not in f.attrs and "sphere" not in f and "hole" in f
    r = run("inspect", tmp_path / "b.h5", "--json")
    assert r.exit_code == 0 and '"artefact": "board"' in r.stdout


SIMULATE_REFUSALS = [
    (["--sphere-center", "800,0,0"], ["--sphere-diameter-mm"]),
    (["--sphere-diameter-mm", 25], ["--sphere-center"]),
    (["--sphere-diameter-mm", 25, "--sphere-center", "800,0"], ["--sphere-center", "3 comma-separated"]),
    (["--sphere-diameter-mm", 25, "--sphere-center", "800,a,0"], ["--sphere-center", "numbers"]),
    (["--sphere-diameter-mm", -3, "--sphere-center", "800,0,0"], ["--sphere-diameter-mm"]),
    (["--sphere-diameter-mm", 25, "--sphere-center", "5000,0,0"], ["--sphere-center", "cannot be reached"]),
    (["--sphere-diameter-mm", 25, "--sphere-center", "800,0,0", "--points-per-sphere", 4],
     ["--points-per-sphere", ">= 5"]),
]


@pytest.mark.parametrize("args,fragments", SIMULATE_REFUSALS)
def test_simulate_sphere_refusals(tmp_path, args, fragments):
    assert_refused(run("simulate", "-o", tmp_path / "s.h5", "--artefact", "sphere", *args), *fragments)
    assert not (tmp_path / "s.h5").exists()


def test_simulate_and_import_refuse_an_unknown_artefact(tmp_path):
    assert_refused(run("simulate", "-o", tmp_path / "s.h5", "--artefact", "cube"), "--artefact", "board or sphere")
    (tmp_path / "l.csv").write_text("hole,z1,q2,q3,q4\n")
    assert_refused(run("import-csv", tmp_path / "l.csv", "-o", tmp_path / "s.h5", "--arm", "ccmma-4dof",
                       "--artefact", "cube"), "--artefact")


def _csv(tmp_path, header, rows) -> Path:
    p = tmp_path / "sph.csv"
    p.write_text("\n".join([header, *rows]) + "\n")
    return p


def test_import_csv_sphere_refusals(tmp_path):
    rows = [f"{k // 5},0.{k},0.1,0.2,0.3" for k in range(10)]
    good = _csv(tmp_path, "sphere,z1,q2,q3,q4", rows)
    base = ("import-csv", good, "-o", tmp_path / "s.h5", "--arm", "ccmma-4dof", "--artefact", "sphere")
    assert_refused(run(*base, "--sphere-u95-mm", 0.001), "--sphere-diameter-mm", "certificate")
    assert_refused(run(*base, "--sphere-diameter-mm", 25), "--sphere-u95-mm")
    assert_refused(run(*base, "--sphere-diameter-mm", 0, "--sphere-u95-mm", 0.001), "--sphere-diameter-mm", "> 0")
    assert_refused(run(*base, "--sphere-diameter-mm", 25, "--sphere-u95-mm", -1), "--sphere-u95-mm", ">= 0")
    r = run(*base, "--sphere-diameter-mm", 25, "--sphere-u95-mm", 0.001, "-q")
    assert r.exit_code == 0, r.output
    holed = _csv(tmp_path, "hole,z1,q2,q3,q4", rows)
    assert_refused(run("import-csv", holed, "-o", tmp_path / "t.h5", "--arm", "ccmma-4dof", "--artefact", "sphere",
                       "--sphere-diameter-mm", 25, "--sphere-u95-mm", 0.001), "unknown column 'hole'")
    few = _csv(tmp_path, "sphere,z1,q2,q3,q4", rows[:9])
    assert_refused(run("import-csv", few, "-o", tmp_path / "u.h5", "--arm", "ccmma-4dof", "--artefact", "sphere",
                       "--sphere-diameter-mm", 25, "--sphere-u95-mm", 0.001), "at least 5", "sphere 1")
    # a board log does not take a sphere column
    board = _csv(tmp_path, "sphere,hole,z1,q2,q3,q4", [f"0,{r}" for r in rows])
    assert_refused(run("import-csv", board, "-o", tmp_path / "v.h5", "--arm", "ccmma-4dof"), "unknown column 'sphere'")


@pytest.mark.parametrize("value,fragment", [(-1.0, "from 0"), ("6 mm", "expected a number"), (500.0, "to 100")])
def test_arm_tip_diameter_refusals(tmp_path, value, fragment):
    doc = load_arm("ccmma-4dof").to_dict()
    doc["tip_diameter_mm"] = value
    (tmp_path / "arm.yaml").write_text(yaml.safe_dump(doc))
    assert_refused(run("simulate", "-o", tmp_path / "s.h5", "--arm", tmp_path / "arm.yaml"), "tip_diameter_mm",
                   fragment)


def test_arm_tip_diameter_round_trips_and_defaults_to_zero(tmp_path):
    arm = load_arm("ccmma-4dof")
    assert arm.tip_diameter_mm == 0.0 and "tip_diameter_mm" not in arm.to_dict()
    doc = arm.to_dict()
    doc["tip_diameter_mm"] = 6.0
    (tmp_path / "arm.yaml").write_text(yaml.safe_dump(doc))
    assert load_arm(tmp_path / "arm.yaml").to_dict()["tip_diameter_mm"] == 6.0


def test_sphere_sessions_carry_no_temperatures(sphere, tmp_path):
    """Refused in the file (inspect) and by simulate."""
    bad = _edited(sphere, tmp_path / "t.h5", lambda f: f.create_dataset("temperature/arm_C", data=np.full(16, 21.0)))
    assert_refused(run("inspect", bad), "/temperature", "sphere session")
    assert_refused(run("simulate", "-o", tmp_path / "s.h5", "--artefact", "sphere", "--sphere-diameter-mm", 25,
                       "--sphere-center", "800,0,0", "--arm-temperature-C", "22"), "no temperatures")
