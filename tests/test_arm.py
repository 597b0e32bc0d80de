"""Arm configs (MODEL.md §1-2): loading by name and path, the shipped paper arm, refusals."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from ccmma_cli.arm import (
    FIELDS,
    PAPER_TABLE2,
    ArmModel,
    arm_from_dict,
    errors_from_dict,
    errors_to_list,
    load_arm,
    parameter_names,
)
from ccmma_cli.errors import ConfigError

CONFIGS = Path(__file__).resolve().parent.parent / "configs"


def _paper_doc() -> dict:
    return yaml.safe_load((CONFIGS / "ccmma-4dof.yaml").read_text(encoding="utf-8"))


def _refused(doc, field: str) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        arm_from_dict(doc, source="test.yaml")
    exc = info.value
    assert exc.field == field
    assert field in str(exc)
    return exc


# ------------------------------------------------------------------------------ loading


@pytest.mark.parametrize("name", ["ccmma-4dof", "compact-4dof"])
def test_load_by_name_and_by_path_agree(name):
    by_name = load_arm(name)
    path = CONFIGS / f"{name}.yaml"
    by_path = load_arm(path)
    by_str = load_arm(str(path))
    assert isinstance(by_name, ArmModel)
    assert by_name.name == name
    assert by_name.n_joints == 4
    for other in (by_path, by_str):
        assert other.name == by_name.name
        assert other.joint_types == by_name.joint_types
        np.testing.assert_array_equal(other.nominal, by_name.nominal)
        np.testing.assert_array_equal(other.ranges, by_name.ranges)
        np.testing.assert_array_equal(other.tool_mm, by_name.tool_mm)


def test_load_by_name_with_yaml_suffix():
    """resolve_config's docstring: 'the name of a config in one of config_dirs() (with or without .yaml)'."""
    arm = load_arm("ccmma-4dof.yaml")
    assert arm.name == "ccmma-4dof"


def test_paper_arm_as_shipped():
    arm = load_arm("ccmma-4dof")
    assert arm.joint_types == ("prismatic", "revolute", "revolute", "revolute")
    np.testing.assert_array_equal(arm.nominal[:, 0], [100.0, 600.0, 500.0, 150.0])
    np.testing.assert_array_equal(arm.nominal[:, 1], [0.0, 40.0, 40.0, -40.0])
    np.testing.assert_array_equal(arm.nominal[:, 2:], np.zeros((4, 3)))
    np.testing.assert_array_equal(arm.tool_mm, np.zeros(3))
    np.testing.assert_allclose(arm.ranges[1:], np.deg2rad([[-145.0, 145.0]] * 3))
    text = " ".join(arm.assumptions)
    for symbol in ("L0", "L1", "L2", "L3"):
        assert symbol in text
    assert "assum" in text.lower()
    np.testing.assert_array_equal(arm.revolute, [False, True, True, True])
    assert arm.reading_units == ("mm", "rad", "rad", "rad")


def test_arm_arrays_are_read_only():
    arm = load_arm("compact-4dof")
    with pytest.raises(ValueError):
        arm.nominal[0, 0] = 1.0
    with pytest.raises(ValueError):
        arm.tool_mm[0] = 1.0


def test_to_dict_round_trip():
    arm = load_arm("compact-4dof")
    again = arm_from_dict(arm.to_dict())
    assert again.name == arm.name
    assert again.joint_types == arm.joint_types
    assert again.joint_names == arm.joint_names
    np.testing.assert_array_equal(again.nominal, arm.nominal)
    np.testing.assert_allclose(again.ranges, arm.ranges, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(again.tool_mm, arm.tool_mm)


# ------------------------------------------------------------------------------ refusals


def test_unknown_top_level_key():
    doc = _paper_doc()
    doc["colour"] = "red"
    _refused(doc, "colour")


def test_unknown_joint_key():
    doc = _paper_doc()
    doc["joints"][1]["gain"] = 2.0
    _refused(doc, "joints[1].gain")


def test_wrong_format():
    doc = _paper_doc()
    doc["format"] = "ccmma-optimizer"
    _refused(doc, "format")


@pytest.mark.parametrize("version", [2, 0, "1", None])
def test_wrong_format_version(version):
    doc = _paper_doc()
    doc["format_version"] = version
    _refused(doc, "format_version")


@pytest.mark.parametrize("jtype", ["spherical", "Revolute", None, 1])
def test_bad_joint_type(jtype):
    doc = _paper_doc()
    doc["joints"][2]["type"] = jtype
    _refused(doc, "joints[2].type")


def test_missing_range():
    doc = _paper_doc()
    del doc["joints"][3]["range_deg"]
    _refused(doc, "joints[3].range")


@pytest.mark.parametrize("key, pair", [("range", [500.0, -500.0]), ("range", [10.0, 10.0]),
                                       ("range_deg", [145, -145]), ("range_deg", [0, 0])])
def test_range_low_not_below_high(key, pair):
    doc = _paper_doc()
    j = 0 if key == "range" else 1
    doc["joints"][j].pop("range", None)
    doc["joints"][j].pop("range_deg", None)
    doc["joints"][j][key] = pair
    _refused(doc, f"joints[{j}].{key}")


def test_range_deg_on_a_prismatic_joint():
    doc = _paper_doc()
    del doc["joints"][0]["range"]
    doc["joints"][0]["range_deg"] = [-10, 10]
    _refused(doc, "joints[0].range_deg")


@pytest.mark.parametrize("value", ["100", None, True, [100.0], float("nan")])
def test_non_numeric_l(value):
    doc = _paper_doc()
    doc["joints"][1]["l"] = value
    _refused(doc, "joints[1].l")


@pytest.mark.parametrize("tool", [[1.0, 2.0], [1.0, 2.0, 3.0, 4.0], 5.0])
def test_tool_of_wrong_length(tool):
    doc = _paper_doc()
    doc["tool_mm"] = tool
    _refused(doc, "tool_mm")


def test_duplicate_joint_names():
    doc = _paper_doc()
    doc["joints"][3]["name"] = doc["joints"][2]["name"]
    exc = _refused(doc, "joints")
    assert doc["joints"][2]["name"] in str(exc)


def test_unknown_config_name_lists_the_known_ones():
    with pytest.raises(ConfigError) as info:
        load_arm("no-such-arm-anywhere")
    text = str(info.value)
    assert "no-such-arm-anywhere" in text
    assert "ccmma-4dof" in text
    assert "compact-4dof" in text


def test_missing_config_path():
    with pytest.raises(ConfigError):
        load_arm(CONFIGS / "does-not-exist.yaml")


def test_the_shipped_doc_is_accepted_unchanged():
    """The refusal tests mutate copies of this document: it must itself be valid."""
    doc = _paper_doc()
    arm = arm_from_dict(copy.deepcopy(doc))
    assert arm.name == doc["name"]


# ------------------------------------------------------------------------------ error tables and names


def test_parameter_names_order():
    names = parameter_names(3)
    assert names == ("l1", "d1", "alpha1", "beta1", "theta1",
                     "l2", "d2", "alpha2", "beta2", "theta2",
                     "l3", "d3", "alpha3", "beta3", "theta3")
    assert load_arm("ccmma-4dof").parameter_names == parameter_names(4)
    assert FIELDS == ("l", "d", "alpha", "beta", "theta")


def test_paper_table2_round_trip():
    listed = errors_to_list(PAPER_TABLE2)
    assert [sorted(row) for row in listed] == [sorted(FIELDS)] * 4
    assert listed[1]["alpha"] == 0.003054
    np.testing.assert_array_equal(errors_from_dict(listed, 4), PAPER_TABLE2)
    np.testing.assert_array_equal(errors_from_dict({"errors": listed}, 4), PAPER_TABLE2)
    # through YAML text too
    np.testing.assert_array_equal(errors_from_dict(yaml.safe_load(yaml.safe_dump(listed)), 4), PAPER_TABLE2)


@settings(max_examples=50, deadline=None)
@given(st.integers(1, 7).flatmap(
    lambda J: st.lists(st.lists(st.floats(-1e3, 1e3, allow_nan=False), min_size=5, max_size=5),
                       min_size=J, max_size=J)))
def test_errors_round_trip_hypothesis(rows):
    table = np.array(rows, dtype=float)
    back = errors_from_dict(errors_to_list(table), table.shape[0])
    np.testing.assert_array_equal(back, table)


def test_errors_from_dict_missing_keys_are_zero_and_refusals():
    table = errors_from_dict([{"l": 0.5}, {}, {"theta": -0.001}], 3)
    expected = np.zeros((3, 5))
    expected[0, 0] = 0.5
    expected[2, 4] = -0.001
    np.testing.assert_array_equal(table, expected)
    with pytest.raises(ConfigError):
        errors_from_dict([{}, {}], 3)
    with pytest.raises(ConfigError) as info:
        errors_from_dict([{}, {"dl": 1.0}, {}], 3)
    assert info.value.field == "errors[1].dl"
    with pytest.raises(ConfigError) as info:
        errors_from_dict([{}, {"l": "x"}, {}], 3)
    assert info.value.field == "errors[1].l"


# ------------------------------------------------------------------------------ the YAML reader


def _every_yaml_text() -> list[str]:
    """The shipped configs and sample goldens plus the strict rules' edge cases."""
    repo = CONFIGS.parent
    texts = [p.read_text(encoding="utf-8") for p in sorted([*CONFIGS.glob("*.yaml"),
                                                           *(repo / "sample_sessions").glob("*.yaml")])]
    return texts + ["x: 1e-5\ny: -2.5E+3\nz: .inf\nw: 0x10\nv: 1_000\n", "a: [1, {b: null, c: ~}]\n", "{}\n", ""]


def test_libyaml_reader_reads_what_the_python_reader_reads():
    """parse_yaml uses libyaml's parser with the same constructor and resolvers when PyYAML has
    it; both must give the same documents (and 1e-5 a float, YAML 1.2's reading)."""
    from ccmma_cli import arm as arm_module
    if yaml.__with_libyaml__ and arm_module._libyaml_limits_nesting():   # the wheels' libyaml 0.2.6
        assert arm_module._LOADER is arm_module._StrictCLoader
    texts = _every_yaml_text()
    assert len(texts) > 8
    for text in texts:
        assert yaml.load(text, Loader=arm_module._LOADER) == yaml.load(text, Loader=arm_module._StrictLoader)  # noqa: S506
    assert arm_module.parse_yaml("x: 1e-5\n") == {"x": 1e-5}


@pytest.mark.parametrize("text, where", [("a: 1\nb: 2\na: 3\n", "lines 1 and 3"),
                                         ("{a: 1, a: 2}\n", "both on line 1"),
                                         ("top:\n  k: [1]\n  k: [2]\n", "lines 2 and 3")])
def test_a_key_given_twice_is_refused_by_both_readers(text, where):
    from ccmma_cli import arm as arm_module
    for loader in {arm_module._LOADER, arm_module._StrictLoader}:
        with pytest.raises(yaml.constructor.ConstructorError, match=f"given twice \\({where}\\)"):
            yaml.load(text, Loader=loader)  # noqa: S506


def test_text_that_is_not_utf8_is_a_clean_error():
    """A damaged attribute that h5py decoded with surrogateescape: libyaml cannot take it, the
    reader still refuses it as invalid YAML naming the file."""
    from ccmma_cli.arm import parse_yaml_text
    with pytest.raises(ConfigError, match="not valid YAML") as info:
        parse_yaml_text("a: \udcff\udcfe\n", "damaged.yaml")
    assert "damaged.yaml" in str(info.value)
