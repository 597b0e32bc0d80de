"""What the documents promise about the files ccmma writes, checked on the files themselves.

- docs/FORMATS.md §2.3: `/truth` of a simulated session, every attribute documented;
  `outlier_indices` int64 even when there are no outliers.
- docs/FORMATS.md §2.4: string attributes are fixed-length UTF-8, under `/truth` too.
- benchmarks/results.json records paths relative to the repository root.
"""

from __future__ import annotations

import re
from pathlib import Path

import h5py
import numpy as np
import pytest
from cliutil import run

REPO = Path(__file__).resolve().parent.parent


def _section(number: str) -> str:
    """The text of docs/FORMATS.md section `number`, up to the next heading."""
    text = (REPO / "docs" / "FORMATS.md").read_text(encoding="utf-8")
    start = text.index(f"\n### {number} ")
    end = text.find("\n#", start + 1)
    return text[start: end if end >= 0 else len(text)]


@pytest.fixture(scope="module")
def simulated(tmp_path_factory):
    """Two simulated sessions: without outliers, and with them."""
    d = tmp_path_factory.mktemp("truth")
    paths = {}
    for name, extra in (("clean", []), ("outliers", ["--outliers", "0.05"])):
        paths[name] = d / f"{name}.h5"
        result = run("simulate", "--seed", 3, "--poses-per-hole", 3, *extra, "-o", paths[name], "-q")
        assert result.exit_code == 0, result.output
    return paths


def test_outlier_indices_are_int64_with_and_without_outliers(simulated):
    with h5py.File(simulated["clean"], "r") as f:
        value = f["truth"].attrs["outlier_indices"]
        assert value.dtype == np.int64 and value.shape == (0,)
    with h5py.File(simulated["outliers"], "r") as f:
        value = f["truth"].attrs["outlier_indices"]
        assert value.dtype == np.int64 and value.size > 0


def test_truth_string_attributes_are_fixed_length_utf8(simulated):
    with h5py.File(simulated["clean"], "r") as f:
        attrs = f["truth"].attrs
        assert attrs["generator"] == b"ccmma-simulate"     # fixed-length strings read back as bytes
        strings = [k for k in attrs if h5py.check_string_dtype(attrs.get_id(k).dtype) is not None]
        assert "generator" in strings
        for key in strings:
            info = h5py.check_string_dtype(attrs.get_id(key).dtype)
            assert info.length is not None, f"/truth attr {key} is a variable-length string"
            assert info.encoding == "utf-8", key


def test_every_truth_attribute_is_documented(simulated):
    documented = set(re.findall(r"`([a-z_0-9]+)`", _section("2.3")))
    with h5py.File(simulated["clean"], "r") as f:
        written = set(f["truth"].attrs)
    assert {"tool_mm", "tip_diameter_mm"} <= written
    assert not written - documented, f"not in docs/FORMATS.md §2.3: {sorted(written - documented)}"


def test_benchmark_results_name_paths_inside_the_repository(monkeypatch):
    monkeypatch.syspath_prepend(str(REPO))
    from benchmarks.common import repo_path

    assert repo_path(REPO / ".venv" / "bin" / "python") == ".venv/bin/python"
    assert repo_path(REPO / "configs" / "gsaa.yaml") == "configs/gsaa.yaml"
    assert repo_path("/usr/bin/python3") == "python3"        # outside: the name alone
    text = (REPO / "benchmarks" / "results.json").read_text(encoding="utf-8")
    assert not re.findall(r'"(?:executable|config)": "/', text)
