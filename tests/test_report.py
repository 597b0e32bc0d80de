"""The HTML report (ccmma_cli/report.py): figures, tables equal to verify's, the output folder."""

from __future__ import annotations

import builtins
import dataclasses
import json
import os
import re
import shutil
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("matplotlib")

import matplotlib.image as mpimg  # noqa: E402

from ccmma_cli import report  # noqa: E402
from ccmma_cli.arm import load_arm  # noqa: E402
from ccmma_cli.atomic import TEMP_PREFIX  # noqa: E402
from ccmma_cli.calibration import calibrate  # noqa: E402
from ccmma_cli.errors import CcmmaError, OutputError  # noqa: E402
from ccmma_cli.objective import Objective  # noqa: E402
from ccmma_cli.result import read_calibration as load_calibration  # noqa: E402
from ccmma_cli.result import write_calibration  # noqa: E402
from ccmma_cli.session import read_session, session_sha256  # noqa: E402
from ccmma_cli.settings import load_optimizer  # noqa: E402
from ccmma_cli.verify import spat_table, verify_session  # noqa: E402

SAMPLES = Path(__file__).resolve().parent.parent / "sample_sessions"
PAPER = SAMPLES / "paper-table2.h5"
OUTLIERS = SAMPLES / "paper-outliers.h5"
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
CHROMIUM = Path("/usr/bin/chromium")


def _calibrate(session_path: Path, name: Path) -> Path:
    s = read_session(session_path)
    cal = calibrate(load_arm(s.arm_name), s, load_optimizer(None), seed=0)
    _, h5_path, _ = write_calibration(name, cal, s, session_sha256(session_path), command=["test"])
    return h5_path


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory) -> Path:
    return _calibrate(PAPER, tmp_path_factory.mktemp("report-cal") / "cal")


@pytest.fixture(scope="module")
def made(calibrated, tmp_path_factory):
    out = tmp_path_factory.mktemp("report-out") / "rep"
    result = report.make_report(calibrated, out, sessions=[PAPER])
    return out, result


@pytest.fixture(scope="module")
def verified(calibrated) -> dict:
    """What `ccmma verify CAL.yaml` computes for the fitted session."""
    return verify_session(load_calibration(calibrated.with_suffix(".yaml")), read_session(PAPER))


class _Page(HTMLParser):
    """The images and the tables (by id: rows of (text, title) cells) of a page."""

    def __init__(self):
        super().__init__()
        self.images: list[dict] = []
        self.tables: dict[str, list[list[tuple[str, str | None]]]] = {}
        self._table = self._row = self._cell = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "img":
            self.images.append(a)
        elif tag == "table":
            self._table = self.tables.setdefault(a.get("id") or f"anon{len(self.tables)}", [])
        elif tag == "tr" and self._table is not None:
            self._row = []
        elif tag in ("td", "th") and self._row is not None:
            self._cell = ["", a.get("title")]

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None:
            self._row.append((self._cell[0].strip(), self._cell[1]))
            self._cell = None
        elif tag == "tr" and self._row is not None:
            self._table.append(self._row)
            self._row = None
        elif tag == "table":
            self._table = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell[0] += data


def _page(out: Path) -> _Page:
    p = _Page()
    p.feed((out / "index.html").read_text(encoding="utf-8"))
    return p


def _f4(v: float) -> str:
    return f"{v:.4f}"


# ------------------------------------------------------------------------------------ outputs

def test_report_writes_index_and_every_figure(made):
    out, result = made
    assert Path(result["index"]) == out / "index.html" and (out / "index.html").is_file()
    names = [Path(p).name for p in result["figures"]]
    assert names == list(report.FIGURES.values())
    for p in result["figures"]:
        assert Path(p).is_file() and Path(p).parent == out
    json.dumps(result)                      # plain types only
    assert not [p for p in out.parent.iterdir() if p.name.startswith(TEMP_PREFIX)]


@pytest.mark.parametrize("name", list(report.FIGURES.values()))
def test_each_figure_is_a_valid_non_blank_png(made, name):
    path = made[0] / name
    assert path.read_bytes()[:8] == PNG_SIGNATURE
    img = mpimg.imread(path)
    h, w = img.shape[:2]
    assert 700 <= w <= 850 and 450 <= h <= 550, (w, h)      # 7 x 4.5 in at 110 dpi
    rgb = np.round(img[..., :3] * 255).astype(np.uint8).reshape(-1, 3)
    _, counts = np.unique(rgb, axis=0, return_counts=True)
    assert counts.size > 1
    assert counts.max() / counts.sum() < 0.97, f"{name} is nearly one colour"


def test_index_references_every_png_with_alt_text(made):
    out, _ = made
    page = _page(out)
    srcs = [im["src"] for im in page.images]
    assert sorted(srcs) == sorted(report.FIGURES.values())
    assert all(not s.startswith(("/", "http", "file:")) for s in srcs)      # relative: the folder moves
    assert all(len(im.get("alt", "")) > 20 for im in page.images)
    assert 'div.id = "imgcheck"' in (out / "index.html").read_text(encoding="utf-8")  # the load-check script


# ------------------------------------------------------------------------------------ numbers

def _stats_rows(rep: dict) -> list[list[str]]:
    rows = []
    for key in ("max", "mean", "std", "count"):
        row = [key]
        for kind in ("position", "length"):
            for stage in ("before", "after"):
                v = rep[stage][kind][key]
                row.append(str(v) if key == "count" else _f4(v))
        rows.append(row)
    return rows


def _spat_rows(spat: list[dict]) -> list[list[str]]:
    return [[str(r["placement"]), str(r["hole"]), str(r["samples"])] +
            [_f4(r[k]) for k in ("spat_2rms", "max_deviation", "spread_x", "spread_y", "spread_z")] for r in spat]


def _length_rows(lengths: list[dict]) -> list[list[str]]:
    return [[f"{r['nominal_mm']:g}", str(r["count"]), _f4(r["mean"]), _f4(r["max"]), _f4(r["mean_signed"])]
            for r in lengths]


def _texts(table) -> list[list[str]]:
    return [[c[0] for c in row] for row in table[1:]]      # without the header row


def test_fitted_tables_in_the_page_equal_verify(made, verified):
    page = _page(made[0])
    assert _texts(page.tables["stats"]) == _stats_rows(verified)
    assert _texts(page.tables["spat"]) == _spat_rows(verified["spat"])
    assert _texts(page.tables["length"]) == _length_rows(verified["length_by_distance"])
    # the full-precision values (cell titles) too, to rounding of the last bit
    titles = [float(c[1]) for row in page.tables["stats"][1:4] for c in row[1:]]
    expected = [verified[stage][kind][key] for key in ("max", "mean", "std") for kind in ("position", "length")
                for stage in ("before", "after")]
    np.testing.assert_allclose(titles, expected, rtol=1e-12, atol=0)


def test_fitted_numbers_returned_equal_verify(made, verified):
    fitted = made[1]["fitted"]
    for key in ("before", "after", "spat", "spat_before", "length_by_distance", "length_by_distance_before"):
        got, want = json.dumps(fitted[key], sort_keys=True), json.dumps(verified[key], sort_keys=True)
        if got != want:     # equal to the last bit in practice; allow rounding
            np.testing.assert_allclose(np.array(re.findall(r"-?\d+\.?\d*(?:e-?\d+)?", got), float),
                                       np.array(re.findall(r"-?\d+\.?\d*(?:e-?\d+)?", want), float), rtol=1e-12)
    assert fitted["max_spat"] == pytest.approx(verified["max_spat"], rel=1e-12)


def test_verified_session_section_equals_verify(made, verified):
    page = _page(made[0])
    assert _texts(page.tables["stats-1"]) == _stats_rows(verified)
    assert _texts(page.tables["spat-1"]) == _spat_rows(verified["spat"])
    assert _texts(page.tables["length-1"]) == _length_rows(verified["length_by_distance"])


def test_identified_and_fixed_tables(made, calibrated):
    doc = load_calibration(calibrated).document
    page = _page(made[0])
    rows = _texts(page.tables["identified"])
    assert [r[0] for r in rows] == doc["identified"]
    for name, value, unc, unit in rows:
        field, j = name.rstrip("0123456789"), int(name.lstrip("abcdefghijklmnopqrstuvwxyz")) - 1
        assert value == f"{doc['errors'][j][field]:+.6f}"
        assert unc == f"{doc['uncertainty'][name]:.6f}"
        assert unit == doc["units"][field]
    fixed = _texts(page.tables["fixed"])
    assert [r[0] for r in fixed] == doc["fixed"]
    assert [r[1] for r in fixed] == [doc["fixed_reasons"][n] for n in doc["fixed"]]


def test_outliers_excluded_report_is_on_the_samples_used(tmp_path):
    """With samples excluded, each sample's hole is still recovered from the arrays alone: the
    per-hole table equals one computed from the session restricted to the samples used."""
    h5 = _calibrate(OUTLIERS, tmp_path / "cal")
    cal = load_calibration(h5)
    fit = report.load_fitted(h5)
    assert (~fit.used).sum() == len(cal.document["rejection"]["excluded"]) > 0
    s = read_session(OUTLIERS)
    u = fit.used
    objective = Objective(cal.arm, s.readings[u], s.hole[u], s.placement[u], s.board_positions_mm)
    want = spat_table(objective.stats(cal.errors), objective)
    result = report.make_report(h5, tmp_path / "rep")
    got = result["fitted"]["spat"]
    assert [r["samples"] for r in got] == [r["samples"] for r in want]
    np.testing.assert_allclose([r["spat_2rms"] for r in got], [r["spat_2rms"] for r in want], rtol=1e-10)
    page = _page(tmp_path / "rep")
    assert len(page.tables["excluded"]) - 1 == len(cal.document["rejection"]["excluded"])


def test_labels_fall_back_to_the_recorded_session(calibrated, monkeypatch):
    by_arrays = report.load_fitted(calibrated).design.labels
    monkeypatch.setattr(report, "_labels_from_arrays", lambda *a: None)
    assert np.array_equal(report.load_fitted(calibrated).design.labels, by_arrays)


# ------------------------------------------------------------------------------- output folder

def test_refuses_a_non_empty_folder_without_force_and_replaces_it_with_force(calibrated, tmp_path):
    out = tmp_path / "rep"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    with pytest.raises(OutputError, match="not empty") as exc:
        report.make_report(calibrated, out)
    assert "--force" in exc.value.fix
    with pytest.raises(OutputError, match="not a report folder"):       # --force replaces only a report
        report.make_report(calibrated, out, force=True)
    assert (out / "keep.txt").read_text() == "mine"
    (out / "keep.txt").unlink()
    report.make_report(calibrated, out)
    first = (out / "index.html").stat().st_ino
    result = report.make_report(calibrated, out, force=True)
    assert Path(result["index"]).is_file() and (out / "index.html").stat().st_ino != first
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rep"]      # no temporary or old folder left


def test_an_empty_folder_is_used_and_a_file_is_refused(calibrated, tmp_path):
    (tmp_path / "empty").mkdir()
    assert Path(report.make_report(calibrated, tmp_path / "empty")["index"]).is_file()
    (tmp_path / "file").write_text("x")
    with pytest.raises(OutputError, match="not a folder"):
        report.make_report(calibrated, tmp_path / "file", force=True)


def test_a_failure_leaves_the_previous_report(calibrated, tmp_path, monkeypatch):
    out = tmp_path / "rep"
    report.make_report(calibrated, out)
    before = {p.name: p.read_bytes() for p in out.iterdir()}

    def boom(*args):
        raise RuntimeError("simulated failure")
    monkeypatch.setattr(report, "fig_convergence", boom)
    with pytest.raises(RuntimeError, match="simulated"):
        report.make_report(calibrated, out, force=True)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rep"]


def test_a_yaml_path_is_read_through_its_h5(calibrated, tmp_path):
    result = report.make_report(calibrated.with_suffix(".yaml"), tmp_path / "rep")
    assert len(result["figures"]) == len(report.FIGURES)


# ------------------------------------------------------------------------------ no matplotlib

def test_missing_matplotlib_is_a_ccmma_error_with_the_install_hint(calibrated, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "matplotlib", None)        # `import matplotlib` raises ImportError
    with pytest.raises(CcmmaError, match="the report needs matplotlib") as exc:
        report.make_report(calibrated, tmp_path / "rep")
    assert "pip install 'ccmma[plot]'" in exc.value.fix
    assert "pip install 'ccmma[plot]'" in str(exc.value)
    assert exc.value.exit_code == 2
    assert not (tmp_path / "rep").exists()


def test_missing_matplotlib_via_import_hook(calibrated, tmp_path, monkeypatch):
    real_import = builtins.__import__

    def fake_import(name, *args, **kwargs):
        if name == "matplotlib" or name.startswith("matplotlib."):
            raise ModuleNotFoundError(f"No module named {name!r}")
        return real_import(name, *args, **kwargs)
    monkeypatch.setattr(builtins, "__import__", fake_import)
    with pytest.raises(report.ReportError, match="needs matplotlib"):
        report.make_report(calibrated, tmp_path / "rep")


# ----------------------------------------------------------------------------- headless browser

def _chromium(tmp_path: Path, *args: str) -> subprocess.CompletedProcess:
    cmd = [str(CHROMIUM), "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           "--disable-extensions", "--hide-scrollbars", f"--user-data-dir={tmp_path / 'profile'}",
           "--virtual-time-budget=5000", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=90)


def test_the_page_loads_every_figure_in_a_headless_browser(made, tmp_path):
    if not CHROMIUM.exists():
        pytest.skip("chromium is not installed at /usr/bin/chromium (apt-get install chromium)")
    out, result = made
    url = (out / "index.html").resolve().as_uri()
    dom = _chromium(tmp_path, "--dump-dom", url)
    assert dom.returncode == 0, dom.stderr[-2000:]
    m = re.search(r'id="imgcheck"[^>]*>figures: (\d+) loaded of (\d+)<', dom.stdout)
    assert m, dom.stdout[-2000:]
    assert int(m.group(2)) == len(result["figures"]) == len(report.FIGURES)
    assert m.group(1) == m.group(2), m.group(0)

    shot = tmp_path / "shot.png"
    r = _chromium(tmp_path, f"--screenshot={shot}", "--window-size=1200,2000", url)
    assert r.returncode == 0 and shot.is_file(), r.stderr[-2000:]
    assert shot.read_bytes()[:8] == PNG_SIGNATURE
    img = mpimg.imread(shot)
    assert img.shape[:2] == (2000, 1200)
    rgb = np.round(img[..., :3] * 255).astype(np.uint8).reshape(-1, 3)
    _, counts = np.unique(rgb, axis=0, return_counts=True)
    assert counts.size > 100 and counts.max() / counts.sum() < 0.97


def test_the_report_folder_can_be_moved(made, tmp_path):
    """Everything is relative: a copy elsewhere still has all its figures."""
    copy = tmp_path / "moved"
    shutil.copytree(made[0], copy)
    for src in (im["src"] for im in _page(copy).images):
        assert (copy / src).is_file()


def test_report_command(calibrated, tmp_path):
    from typer.testing import CliRunner

    from ccmma_cli.cli import app
    runner = CliRunner()
    out = tmp_path / "rep"
    r = runner.invoke(app, ["report", str(calibrated), "-o", str(out), "--json"])
    assert r.exit_code == 0, r.output
    rep = json.loads(r.stdout)
    assert Path(rep["index"]).is_file() and len(rep["figures"]) == 5
    r = runner.invoke(app, ["report", str(calibrated), "-o", str(out)])
    assert r.exit_code == 2 and "--force" in " ".join(r.output.split())


# ------------------------------------------------------------------------------- at scale

def _labels_brute(before, after, counts):
    """The exact cost of every group for every sample (the label rule without the shortcut)."""
    n, g_count = before.positions_mm.shape[0], before.centroids_mm.shape[0]
    cost = np.zeros((n, g_count))
    for st in (before, after):
        for g in range(g_count):
            cost[:, g] += np.abs(np.linalg.norm(st.positions_mm - st.centroids_mm[g], axis=1) - st.position_errors_mm)
    labels = np.argmin(cost, axis=1)
    scale = 1.0 + float(np.max(np.abs(before.positions_mm)))
    if np.any(cost[np.arange(n), labels] > 1e-9 * scale):
        return None
    cost[np.arange(n), labels] = np.inf
    if g_count > 1 and np.any(np.min(cost, axis=1) < 1e-6 * scale):
        return None
    if not np.array_equal(np.bincount(labels, minlength=g_count), counts):
        return None
    return labels


def test_label_recovery_equals_the_exact_cost_of_every_group(calibrated, monkeypatch):
    fit = report.load_fitted(calibrated)
    b, a, counts = fit.before, fit.after, fit.design.group_count
    monkeypatch.setattr(report, "LABEL_BLOCK", 37)          # many blocks, a short last one
    want = _labels_brute(b, a, counts)
    assert want is not None and np.array_equal(report._labels_from_arrays(b, a, counts), want)
    # a sample moved onto the midpoint of two centroids (its errors made to match both): ambiguous
    g0, g1 = int(want[0]), (int(want[0]) + 1) % counts.size
    moved = []
    for st in (b, a):
        pos, err = st.positions_mm.copy(), st.position_errors_mm.copy()
        pos[0] = 0.5 * (st.centroids_mm[g0] + st.centroids_mm[g1])
        err[0] = np.linalg.norm(pos[0] - st.centroids_mm[g0])
        moved.append(dataclasses.replace(st, positions_mm=pos, position_errors_mm=err))
    assert _labels_brute(*moved, counts) is None
    assert report._labels_from_arrays(*moved, counts) is None
    # a stored error that no group reproduces
    bad = dataclasses.replace(a, position_errors_mm=a.position_errors_mm + 1e-3)
    assert report._labels_from_arrays(b, bad, counts) is None


def test_the_figures_drawn_in_a_child_are_the_same_files(calibrated, tmp_path, monkeypatch):
    monkeypatch.setattr(report, "FORK_ABOVE", 10**12)                 # every figure in this process
    one = report.make_report(calibrated, tmp_path / "one")
    monkeypatch.undo()
    assert report.FORK_ABOVE < 10**6 and report.CHILD_FIGURES
    drawn_by = {}
    for name in report.FIGURES:                                         # which process drew what
        real = getattr(report, {"identified_errors": "fig_identified"}.get(name, f"fig_{name}"))

        def spy(figs, fit, real=real, name=name):
            drawn_by[name] = os.getpid()
            real(figs, fit)
        monkeypatch.setattr(report, real.__name__, spy)
    two = report.make_report(calibrated, tmp_path / "two")
    assert [Path(p).name for p in two["figures"]] == [Path(p).name for p in one["figures"]]
    for p in one["figures"]:
        assert Path(p).read_bytes() == (tmp_path / "two" / Path(p).name).read_bytes(), p
    # the parent drew its share itself; the child's were drawn elsewhere (the parent never ran them)
    assert set(drawn_by) == set(report.FIGURES) - set(report.CHILD_FIGURES)
    assert set(drawn_by.values()) == {os.getpid()}
    # a child that fails: the parent draws its figures itself
    real, parent = report.fig_hole_deviations, os.getpid()

    def fails_in_child(figs, fit):
        if os.getpid() != parent:
            raise RuntimeError("child")
        real(figs, fit)
    monkeypatch.setattr(report, "fig_hole_deviations", fails_in_child)
    three = report.make_report(calibrated, tmp_path / "three")
    for p in one["figures"]:
        assert (tmp_path / "three" / Path(p).name).read_bytes() == Path(p).read_bytes(), p
    assert len(three["figures"]) == len(one["figures"])


def test_the_capped_scatter_keeps_every_hole_share_and_both_panels_extremes():
    from ccmma_cli.design import make_design
    rng = np.random.default_rng(11)
    n, cap, k = 60_000, 5_000, 25
    hole = rng.integers(0, 4, n)
    hole[:10] = 4                                      # a small hole: drawn whole
    design = make_design(hole, np.zeros(n, dtype=np.int64), np.c_[np.arange(5) * 100.0, np.zeros((5, 2))])
    dev = rng.standard_normal((n, 3)) * [1.0, 1.0, 5.0]   # z wider than x-y: its extremes are not x-y's
    shown = report.shown_samples(design, dev, cap, k)
    total = sum(m.size for m in shown)
    assert cap <= total <= cap + design.n_groups * (2 * k + 1)
    for g, m in enumerate(shown):
        idx = design.order[design.group_start[g]:design.group_start[g + 1]]
        assert np.all(np.diff(m) > 0) and np.isin(m, idx).all()     # recording order, the hole's own
        if idx.size <= k:
            assert m.size == idx.size
            continue
        assert m.size >= cap * idx.size // n
        xy = np.hypot(dev[:, 0], dev[:, 1])
        assert xy[m].max() == xy[idx].max() and np.abs(dev[m, 2]).max() == np.abs(dev[idx, 2]).max()
        assert np.sort(xy[m])[-k:].tolist() == np.sort(xy[idx])[-k:].tolist()
    # at or below the cap every sample is drawn
    small = make_design(hole[:cap], np.zeros(cap, dtype=np.int64), np.c_[np.arange(5) * 100.0, np.zeros((5, 2))])
    assert sum(m.size for m in report.shown_samples(small, dev[:cap], cap, k)) == cap


def test_a_failed_fork_or_a_hung_child_leaves_the_parent_drawing(calibrated, tmp_path, monkeypatch):
    one = report.make_report(calibrated, tmp_path / "one")

    def no_fork():
        raise BlockingIOError(11, "Resource temporarily unavailable")
    with monkeypatch.context() as m:
        m.setattr(os, "fork", no_fork)
        two = report.make_report(calibrated, tmp_path / "two")
    real, parent = report.fig_convergence, os.getpid()

    def hangs_in_child(figs, fit):
        if os.getpid() != parent:
            import time
            time.sleep(120)
        real(figs, fit)
    monkeypatch.setattr(report, "fig_convergence", hangs_in_child)
    monkeypatch.setattr(report, "CHILD_TIMEOUT_S", 1.0)
    three = report.make_report(calibrated, tmp_path / "three")
    for r, name in ((two, "two"), (three, "three")):
        assert [Path(p).name for p in r["figures"]] == [Path(p).name for p in one["figures"]]
        for p in one["figures"]:
            assert (tmp_path / name / Path(p).name).read_bytes() == Path(p).read_bytes(), (name, p)
