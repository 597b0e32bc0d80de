"""Temperatures in sessions and arm configs (thermal.py, the session reader): the scales they imply,
independently of ccmma, and every refusal through the CLI."""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
import yaml
from cliutil import assert_refused, run

from ccmma_cli import thermal
from ccmma_cli.arm import arm_from_dict, load_arm
from ccmma_cli.session import read_session, write_session

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "sample_sessions" / "paper-table2.h5"


def warm_session(tmp_path: Path, **fields) -> Path:
    s = read_session(PAPER)
    defaults = {"board_cte_per_K": 1.15e-5, "board_temperature_C": np.array([26.0]),
                "arm_temperature_C": np.linspace(20.0, 28.0, s.n_samples)}
    path = tmp_path / "warm.h5"
    write_session(path, dataclasses.replace(s, **{**defaults, **fields}))
    return path


def aluminium_arm():
    doc = yaml.safe_load((ROOT / "configs" / "ccmma-4dof.yaml").read_text())
    for jd in doc["joints"]:
        jd["cte_per_K"] = 23e-6
    doc["tool_cte_per_K"] = 11.5e-6
    return arm_from_dict(doc)


def test_round_trip_and_inspect(tmp_path):
    path = warm_session(tmp_path)
    s = read_session(path)
    assert s.board_cte_per_K == 1.15e-5 and s.board_temperature_C.tolist() == [26.0]
    np.testing.assert_array_equal(s.arm_temperature_C, np.linspace(20.0, 28.0, s.n_samples))
    r = run("inspect", path, "--json")
    assert r.exit_code == 0, r.output
    assert '"board_C": 26.0' in r.stdout and '"max": 28.0' in r.stdout


def test_scales_equal_a_plain_computation():
    arm = aluminium_arm()
    t = np.array([20.0, 26.0, 14.5])
    np.testing.assert_allclose(thermal.link_scales(arm, t, 3), np.array([[1.0] * 4, [1 + 23e-6 * 6] * 4,
                                                                        [1 - 23e-6 * 5.5] * 4]), rtol=0, atol=1e-15)
    per_joint = np.array([[20.0, 21.0, 22.0, 23.0]])
    np.testing.assert_allclose(thermal.link_scales(arm, per_joint, 1), [[1, 1 + 23e-6, 1 + 46e-6, 1 + 69e-6]])
    np.testing.assert_allclose(thermal.tool_scales(arm, per_joint, 1), [1 + 11.5e-6 * 3])
    assert thermal.link_scales(load_arm("ccmma-4dof"), t, 3) is None        # nothing expands
    assert thermal.link_scales(arm, None, 3) is None                          # no temperatures
    assert thermal.board_scale(1.15e-5, np.array([26.0, 20.0]), 0) == pytest.approx(1 + 6.9e-5, abs=1e-15)
    assert thermal.board_scale(None, None, 0) == 1.0


def test_corrections_are_the_scale_of_the_effect(tmp_path):
    """The brief's numbers: a steel board at 26 °C is 62 µm longer over 900 mm; an aluminium 600 mm link 83 µm."""
    s = read_session(warm_session(tmp_path, arm_temperature_C=np.full(500, 26.0)))
    c = thermal.corrections(aluminium_arm(), s)
    assert c.board_um[0] == pytest.approx(900 * 6 * 11.5e-6 * 1e3)          # 62.1 µm
    assert c.links_um["l2"] == pytest.approx(600 * 6 * 23e-6 * 1e3)           # 82.8 µm


@pytest.mark.parametrize("edit,field,words", [
    (lambda f: f.create_dataset("temperature/board_C", data=np.array([26.0, 27.0])), "/temperature/board_C",
     "expected shape (1,)"),
    (lambda f: f.create_dataset("temperature/arm_C", data=np.full((500, 3), 25.0)), "/temperature/arm_C",
     "expected shape (500,) or (500, 4)"),
    (lambda f: f.create_dataset("temperature/arm_C", data=np.full(500, np.nan)), "/temperature/arm_C", "NaN"),
    (lambda f: f.create_dataset("temperature/arm_C", data=np.full(500, 75.0)), "/temperature/arm_C",
     "between 0 and 50"),
    (lambda f: f.create_dataset("temperature/arm_C", data=np.full(500, 299.0)), "/temperature/arm_C", "Celsius"),
    (lambda f: f.create_dataset("temperature/board_C", data=np.array([26.0])), "/board attr cte_per_K",
     "expansion coefficient"),
    (lambda f: f["board"].attrs.create("cte_per_K", 11.5), "/board attr cte_per_K", "1/K"),
    (lambda f: f.create_dataset("temperature/room_C", data=np.array([20.0])), "/temperature/room_C", "unknown"),
    (lambda f: f.create_dataset("temperature/arm_C", data=np.full(500, 25, dtype=np.int32)), "/temperature/arm_C",
     "floating-point"),
], ids=["board-shape", "arm-shape", "nan", "hot", "kelvin", "board-without-cte", "cte-not-per-K", "unknown",
        "integer"])
def test_refusals_through_the_cli(tmp_path, edit, field, words):
    path = tmp_path / "s.h5"
    shutil.copyfile(PAPER, path)
    with h5py.File(path, "a") as f:
        edit(f)
    assert_refused(run("inspect", path), str(path), f"field '{field}'", words)
    assert_refused(run("calibrate", path, "-o", tmp_path / "c"), f"field '{field}'")


def test_arm_config_refuses_a_coefficient_that_is_not_per_kelvin(tmp_path):
    doc = yaml.safe_load((ROOT / "configs" / "ccmma-4dof.yaml").read_text())
    doc["joints"][1]["cte_per_K"] = 23.0                    # µm/m/K written as if it were 1/K
    path = tmp_path / "arm.yaml"
    path.write_text(yaml.safe_dump(doc))
    assert_refused(run("calibrate", PAPER, "--arm", path, "-o", tmp_path / "c", "--force-arm"),
                   "field 'joints[1].cte_per_K'", "1/K")
    doc["joints"][1]["cte_per_K"] = 23e-6
    doc["tool_cte_per_K"] = "warm"
    path.write_text(yaml.safe_dump(doc))
    assert_refused(run("calibrate", PAPER, "--arm", path, "-o", tmp_path / "c", "--force-arm"), "tool_cte_per_K")
