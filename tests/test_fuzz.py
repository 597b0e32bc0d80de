"""Fuzzing every reader of user files: sessions (HDF5), arm configs, optimizer configs, threshold
specs, golden files and CSV logs. Every input must end in a valid result or a CcmmaError
(ConfigError / SessionError / CalibrationError): never another exception type, never a hang.

Bugs found are pinned by deterministic reproducers at the end of this file: xfail(strict=True)
while open, plain regression tests once fixed. The fuzz tests recognise open bugs by where the
exception comes from (`KNOWN_BUGS`: the file and source line in ccmma_cli and the exception type),
so they stay green while a bug is open and still fail on anything new. When a bug is fixed its
reproducer XPASSes: remove the xfail mark and the matching KNOWN_BUGS entry.

Runs are derandomized (the same examples every time); CCMMA_FUZZ_RANDOM=1 explores new ones.
Corrupt HDF5 bytes are read in a worker process because HDF5 itself can crash on them (B8).
"""

from __future__ import annotations

import collections
import contextlib
import copy
import faulthandler
import json
import math
import os
import select
import shutil
import signal
import subprocess
import sys
import tempfile
import traceback
from pathlib import Path

import h5py
import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, example, given, reject, settings
from hypothesis import event as _event
from hypothesis import note as _note
from hypothesis import strategies as st
from hypothesis.errors import InvalidArgument
from typer.testing import CliRunner

from ccmma_cli.arm import ArmModel, arm_from_dict, load_arm
from ccmma_cli.cli import app
from ccmma_cli.errors import CcmmaError
from ccmma_cli.regress import compare, read_golden
from ccmma_cli.session import UNITS, Session, read_session, write_session
from ccmma_cli.settings import OptimizerConfig, load_optimizer, optimizer_from_dict
from ccmma_cli.verify import Thresholds, load_thresholds

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "sample_sessions" / "paper-table2.h5"
GOLDEN = ROOT / "sample_sessions" / "paper-table2.expected.yaml"
ARM_YAML = ROOT / "configs" / "ccmma-4dof.yaml"
GSAA_YAML = ROOT / "configs" / "gsaa.yaml"
THRESHOLDS = {"format": "ccmma-thresholds", "format_version": 1, "max_position_mean": 0.05,
              "max_position_max": 0.2, "max_length_max": 0.1, "max_spat": 0.1}
HANG_S = 30          # one example that takes longer than this is a hang: dump the stacks and exit

FUZZ = dict(deadline=None, database=None, derandomize=not os.environ.get("CCMMA_FUZZ_RANDOM"),
            suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow,
                                   HealthCheck.data_too_large, HealthCheck.filter_too_much])
runner = CliRunner()


def note(text: str) -> None:
    """hypothesis.note inside a test run by hypothesis; nothing in a plain test (the reproducers)."""
    with contextlib.suppress(InvalidArgument):
        _note(text)


def event(text: str) -> None:
    with contextlib.suppress(InvalidArgument):
        _event(text)

# Open bugs the fuzz tests tolerate, each pinned by an xfail(strict=True) reproducer at the end:
# (file in ccmma_cli, text on the source line that raised, exception types) -> the bug.
# Empty now: B1-B7, B9, B10 and C1-C4 (see the regression tests at the end) were fixed while this
# suite was written. B8 (HDF5 itself crashing or hanging) is recognised in check_worker_result.
KNOWN_BUGS: dict[tuple[str, str, tuple[type, ...]], str] = {}


def known_bug(exc: BaseException) -> str | None:
    """The known bug that raised exc (by its innermost ccmma_cli frame), or None."""
    ours = [f for f in traceback.extract_tb(exc.__traceback__) if "ccmma_cli" in f.filename]
    if not ours:
        return None
    last = ours[-1]
    for (name, text, types), bug in KNOWN_BUGS.items():
        if Path(last.filename).name == name and text in (last.line or "") and isinstance(exc, types):
            return bug
    return None


@contextlib.contextmanager
def no_hang():
    faulthandler.dump_traceback_later(HANG_S, exit=True)
    try:
        yield
    finally:
        faulthandler.cancel_dump_traceback_later()


def outcome(fn, *args, **kwargs):
    """fn(...) -> ("ok", value) | ("refused", CcmmaError) | ("known", bug); anything else fails."""
    with no_hang():
        try:
            value = fn(*args, **kwargs)
            event(f"{fn.__name__}: ok")
            return "ok", value
        except CcmmaError as exc:
            assert str(exc).strip(), "a refusal says something"
            event(f"{fn.__name__}: {type(exc).__name__}")
            return "refused", exc
        except Exception as exc:   # the point of the test
            bug = known_bug(exc)
            if bug is None:
                raise AssertionError(f"{fn.__name__} raised {type(exc).__name__} (not a CcmmaError): "
                                     f"{exc}") from exc
            note(f"known bug {bug}: {type(exc).__name__}: {exc}")
            event(f"{fn.__name__}: known bug {bug[:3]}")
            return "known", bug


def invoke(args):
    """runner.invoke, then a reset of the CLI's rich consoles: bug B7 leaves text rich could not
    encode in a console's buffer, and every later print in this process (other test files too)
    would fail on it again."""
    from ccmma_cli import cli
    try:
        return runner.invoke(app, [str(a) for a in args])
    finally:
        for console in (cli.out, cli.err):
            del console._buffer[:]
            console._buffer_index = 0


def check_cli(args: list[str], expected: str | None = None):
    """The CLI on args: exit 0 or 2, no traceback (known bugs excepted); `expected` is the
    library's outcome for the same input ("ok" must mean exit 0, "refused" exit 2)."""
    with no_hang():
        r = invoke(args)
    if r.exception is not None and not isinstance(r.exception, SystemExit):
        bug = known_bug(r.exception)
        if bug:
            note(f"known bug {bug}: {r.exception!r}")
            return r
        raise AssertionError(f"{args[0]} raised {type(r.exception).__name__}: {r.exception}") from r.exception
    assert r.exit_code in (0, 2), r.output
    assert "Traceback" not in r.output
    if expected in ("ok", "refused"):
        assert (r.exit_code == 0) == (expected == "ok"), (expected, r.output)
    return r


# =============================================================================== a. sessions

N_HOLES = 5


def _small_session(certified: bool) -> Session:
    """2 placements x 3 holes x 4 samples: N = 24, J = 4 (as in test_session.py)."""
    rng = np.random.default_rng(7)
    placement = np.repeat(np.array([0, 1]), 12)
    hole = np.tile(np.repeat(np.array([0, 1, 2]), 4), 2)
    readings = np.column_stack([rng.uniform(-400.0, 400.0, 24), rng.uniform(-2.5, 2.5, (24, 3))])
    positions = np.column_stack([np.arange(N_HOLES) * 100.0, np.zeros(N_HOLES), np.zeros(N_HOLES)])
    return Session(arm_name="ccmma-4dof", readings=readings, hole=hole, placement=placement, pitch_mm=100.0,
                   n_holes=N_HOLES, board_positions_mm=positions, units=("mm", "rad", "deg", "rad"),
                   created="2024-05-01T10:00:00+00:00", time_s=np.arange(24) * 0.25,
                   board_positions_certified=certified, meta={"operator": "A. Tester", "notes": "fuzz"})


@pytest.fixture(scope="module")
def bases(tmp_path_factory) -> dict[str, Path]:
    """Valid starting points: two small hand-made sessions (with and without certified hole
    positions, deg and rad columns) and a copy of the paper's simulated session (with /truth)."""
    d = tmp_path_factory.mktemp("bases")
    out = {"certified": write_session(d / "certified.h5", _small_session(True), angle_unit="deg"),
           "nominal": write_session(d / "nominal.h5", _small_session(False)),
           "paper": Path(shutil.copyfile(PAPER, d / "paper.h5"))}
    for p in out.values():
        assert isinstance(read_session(p), Session)
    return out


@pytest.fixture
def case(tmp_path) -> Path:
    return tmp_path / "case.h5"


DATASETS = ["readings", "hole", "placement", "time", "board/positions_mm", "truth/errors", "board", "truth"]
ATTR_SITES = [("/", "format"), ("/", "format_version"), ("/", "arm"), ("/", "created"), ("/", "operator"),
              ("/", "instrument_serial"), ("/", "notes"), ("readings", "units"), ("board", "pitch_mm"),
              ("board", "n_holes"), ("hole", "units"), ("truth", "seed")]
DTYPES = ["int8", "uint8", "uint16", "int32", "int64", "uint64", "float16", "float32", "float64", "longdouble",
          "complex64", "complex128", "bool", "S8", "vlen-str", "enum", "compound", "ref"]
SPECIAL_FLOATS = [math.nan, math.inf, -math.inf, 1e308, -1e308, 5e-324, -0.0, 0.0, 1.0, -1.0]
# no values between ~1e6 and 1e12: a board of that many holes is allocated for real (slow, GBs)
SPECIAL_INTS = [0, 1, 2, 3, -1, 4, 5, 9, 10, 11, 2**31 - 1, -2**31, 2**62, 2**63 - 1, -2**63, 10**12]
UNIT_WORDS = ["mm", "rad", "deg", "MM", "Rad", "degree", "", " mm", "mm ", "µm", "°", "m", "rad\x7f", "[/]",
              "[bold]"]

safe_text = st.text(st.characters(exclude_categories=("Cs",), exclude_characters="\x00"), max_size=24)
dims = st.sampled_from([0, 1, 2, 3, 4, 5, "N", "J", "N+1", "H"])
shapes = st.one_of(st.just(()), st.tuples(dims), st.tuples(dims, dims), st.tuples(dims, dims, dims))
str_arrays = st.lists(st.one_of(st.sampled_from(UNIT_WORDS), safe_text), max_size=6)
attr_values = st.one_of(
    safe_text,
    st.sampled_from(["ccmma-session", "ccmma-session ", "CCMMA-SESSION", "ccmma-4dof", "1", "1.0", "", "[/]"]),
    st.binary(max_size=16),
    st.binary(max_size=16).map(np.bytes_),
    st.sampled_from([b"ccmma-session", b"\xff\xfe", b"ccmma-4dof", b"\xc3\x28"]).map(np.bytes_),
    st.sampled_from(SPECIAL_INTS).map(np.int64),
    st.integers(-1000, 1000).map(np.int64),
    st.sampled_from([np.uint64(2**64 - 1), np.uint8(1), np.int8(1), np.int16(-1), np.uint32(10)]),
    st.sampled_from(SPECIAL_FLOATS).map(np.float64),
    st.floats(allow_nan=True, allow_infinity=True).map(np.float64),
    st.sampled_from([np.float32(1.0), np.float16(100.0), np.longdouble(100.0)]),
    st.booleans().map(np.bool_),
    st.complex_numbers(max_magnitude=1e3).map(np.complex128),
    str_arrays.map(lambda v: np.array(v, dtype=h5py.string_dtype())),
    str_arrays.map(lambda v: np.array([s.encode() for s in v], dtype="S")),
    str_arrays.map(lambda v: np.array(v, dtype=h5py.string_dtype()).reshape(1, -1)),
    st.lists(st.sampled_from(SPECIAL_INTS), max_size=5).map(lambda v: np.array(v, dtype=np.int64)),
    st.lists(st.sampled_from(SPECIAL_FLOATS), min_size=1, max_size=5).map(np.array),
    st.just(np.empty(0)),
)

ops = st.one_of(
    st.tuples(st.just("delete"), st.sampled_from(DATASETS)),
    st.tuples(st.just("delete_attr"), st.sampled_from(ATTR_SITES)),
    st.tuples(st.just("replace"), st.sampled_from(DATASETS + ["board/extra", "extra"]), st.sampled_from(DTYPES),
              shapes, st.integers(0, 2**32 - 1), st.sampled_from(["small", "full", "special"])),
    st.tuples(st.just("inject"), st.sampled_from(["readings", "hole", "placement", "time", "board/positions_mm"]),
              st.floats(0, 1), st.one_of(st.sampled_from(SPECIAL_FLOATS), st.sampled_from(SPECIAL_INTS))),
    st.tuples(st.just("set_attr"), st.sampled_from(ATTR_SITES), attr_values),
    st.tuples(st.just("units"), st.lists(st.sampled_from(UNIT_WORDS), min_size=0, max_size=6),
              st.sampled_from(["vlen", "fixed", "list"])),
    st.tuples(st.just("extra"), st.sampled_from(["/", "board", "truth", "board/deeper"]),
              st.sampled_from(["extra", "positions_mm", "readings", "hole", "x y", "é", "truth"]),
              st.sampled_from(["group", "dataset", "attr", "soft", "hard", "external", "string"])),
)


def _dim(d, n, j, h):
    return {"N": n, "J": j, "N+1": n + 1, "H": h}.get(d, d)


def _values(dtype: str, shape, seed: int, fill: str, f: h5py.File):
    """Data of that dtype and shape: small values, the dtype's full range, or special values."""
    rng = np.random.default_rng(seed)
    size = int(np.prod(shape)) if shape else 1
    if dtype == "vlen-str":
        return np.array(rng.choice(UNIT_WORDS, size=size), dtype=h5py.string_dtype()).reshape(shape), \
            h5py.string_dtype()
    if dtype == "S8":
        return np.array([w.encode("utf-8")[:8] for w in rng.choice(UNIT_WORDS, size=size)], dtype="S8") \
            .reshape(shape), "S8"
    if dtype == "enum":
        dt = h5py.enum_dtype({"A": 0, "B": 1, "C": 2, "Z": 7}, basetype="i1")
        return rng.choice([0, 1, 2, 7], size=size).astype("i1").reshape(shape), dt
    if dtype == "compound":
        dt = np.dtype([("hole", "i4"), ("x", "f8")])
        a = np.zeros(size, dtype=dt)
        a["hole"] = rng.integers(0, 3, size)
        return a.reshape(shape), dt
    if dtype == "ref":
        return np.array([f.ref] * size, dtype=h5py.ref_dtype).reshape(shape), h5py.ref_dtype
    dt = np.dtype(dtype)
    if dt.kind == "b":
        return rng.integers(0, 2, size).astype(bool).reshape(shape), dt
    if dt.kind in "iu":
        info = np.iinfo(dt)
        if fill == "full":
            a = rng.integers(info.min, info.max, size, dtype=dt, endpoint=True)
        elif fill == "special":
            a = np.resize(np.array([v for v in SPECIAL_INTS if info.min <= v <= info.max], dtype=dt), size)
            rng.shuffle(a)
        else:
            a = rng.integers(max(info.min, -2), min(info.max, 10), size, endpoint=True).astype(dt)
        return a.reshape(shape), dt
    with np.errstate(over="ignore"):
        if fill == "special":
            a = rng.choice(np.array(SPECIAL_FLOATS), size).astype(dt)
        elif fill == "full" and dt.kind == "f":
            a = (rng.standard_normal(size) * 10.0 ** rng.integers(-300, 300, size)).astype(dt)
        else:
            a = rng.uniform(-3, 3, size).astype(dt)
    if dt.kind == "c":
        a = a + 1j * rng.uniform(-1, 1, size)
    return a.reshape(shape), dt


def _apply(f: h5py.File, op) -> None:
    kind = op[0]
    ds = f.get("readings")
    n, j = ds.shape if isinstance(ds, h5py.Dataset) and ds.ndim == 2 else (24, 4)
    if kind == "delete":
        if op[1] in f:
            del f[op[1]]
    elif kind == "delete_attr":
        where, key = op[1]
        if where in f and key in f[where].attrs:
            del f[where].attrs[key]
    elif kind == "replace":
        _, name, dtype, shape, seed, fill = op
        data, dt = _values(dtype, tuple(_dim(d, n, j, N_HOLES) for d in shape), seed, fill, f)
        if name in f:
            del f[name]
        parent = name.rpartition("/")[0] or "/"
        if parent not in f:
            f.create_group(parent)
        if isinstance(f[parent], h5py.Group):
            f.create_dataset(name, data=data, dtype=dt)
    elif kind == "inject":
        _, name, where, value = op
        ds = f.get(name)
        if not isinstance(ds, h5py.Dataset) or ds.size == 0:
            return
        if ds.dtype.kind in "iu":
            info = np.iinfo(ds.dtype)
            if not (isinstance(value, int) and info.min <= value <= info.max):
                return
        elif ds.dtype.kind != "f":
            return
        a = ds[()]
        flat = a.reshape(-1)
        flat[min(int(where * flat.size), flat.size - 1)] = value
        ds[...] = flat.reshape(a.shape)
    elif kind == "set_attr":
        (where, key), value = op[1], op[2]
        if where in f:
            f[where].attrs[key] = value
    elif kind == "units":
        _, words, form = op
        if "readings" in f:
            if form == "vlen":
                f["readings"].attrs["units"] = np.array(words, dtype=h5py.string_dtype())
            elif form == "fixed":
                f["readings"].attrs["units"] = np.array([w.encode() for w in words], dtype="S")
            else:
                f["readings"].attrs["units"] = words if words else np.empty(0)
    elif kind == "extra":
        _, parent, name, what = op
        if parent not in f:
            f.create_group(parent)
        g = f[parent]
        if not isinstance(g, h5py.Group):
            return
        if what == "attr":
            g.attrs[name] = "extra"
            return
        if name in g:
            del g[name]
        if what == "group":
            g.create_group(name).attrs["x"] = 1
        elif what == "dataset":
            g[name] = np.arange(6.0)
        elif what == "string":
            g[name] = np.array(["a", "b"], dtype=h5py.string_dtype())
        elif what == "soft":
            g[name] = h5py.SoftLink("/readings")
        elif what == "hard":
            if isinstance(f.get("readings"), h5py.Dataset):
                g[name] = f["readings"]
        elif what == "external":
            g[name] = h5py.ExternalLink("elsewhere.h5", "/readings")


def _mutated(bases, case: Path, base: str, mutations) -> Path:
    shutil.copyfile(bases[base], case)
    try:
        with h5py.File(case, "r+") as f:
            for op in mutations:
                _apply(f, op)
    except (TypeError, ValueError, OSError, KeyError) as exc:   # h5py cannot store this mutation
        note(f"mutation not applicable: {exc!r}")
        reject()
    return case


def session_violations(s: Session, path: Path | None = None) -> tuple[list[str], list[str]]:
    """What a valid Session promises: (violations, notes); ([], []) when valid. `path` (the file
    read) is for notes on known bugs in its content; none are open."""
    bad, notes = [], []
    n, j = s.readings.shape
    if not (n >= 1 and j >= 1 and s.readings.dtype == np.float64 and np.isfinite(s.readings).all()):
        bad.append("readings")
    if s.hole.shape != (n,) or s.placement.shape != (n,) or s.hole.dtype != np.int64:
        bad.append("index shapes")
    if n and not ((s.hole >= 0).all() and (s.hole < s.n_holes).all()):
        bad.append("hole range")
    if n and not (s.placement >= 0).all():
        bad.append("negative placement")
    if not (s.n_holes >= 2 and math.isfinite(s.pitch_mm) and s.pitch_mm > 0):
        bad.append("board attrs")
    if s.board_positions_mm.shape != (s.n_holes, 3) or not np.isfinite(s.board_positions_mm).all():
        bad.append("non-finite board positions")
    if len(s.units) != j or any(u not in UNITS for u in s.units):
        bad.append("units")
    if s.time_s is not None and (s.time_s.shape != (n,) or not np.isfinite(s.time_s).all()):
        bad.append("time")
    if not (isinstance(s.arm_name, str) and s.arm_name.strip()):
        bad.append("arm name")
    if s.hole.shape == s.placement.shape:
        _, counts = np.unique(np.stack([s.placement, s.hole], 1), axis=0, return_counts=True)
        if (counts < 3).any():
            bad.append("samples per hole")
    return bad, notes


def check_read_session(path: Path) -> str:
    with np.errstate(over="ignore"):
        kind, value = outcome(read_session, path)
    if kind == "ok":
        assert isinstance(value, Session)
        bad, notes = session_violations(value, path)
        for text in notes:
            note(text)
        assert not bad, bad
    return kind


@given(base=st.sampled_from(["certified", "nominal", "paper"]), mutations=st.lists(ops, min_size=1, max_size=4))
@settings(max_examples=220, **FUZZ)
@example(base="nominal", mutations=[("set_attr", ("board", "n_holes"), np.int64(2**62))])
@example(base="paper", mutations=[("set_attr", ("board", "pitch_mm"), np.float64(1e308))])
@example(base="nominal", mutations=[("replace", "placement", "uint64", ("N",), 1, "full")])
@example(base="certified", mutations=[("set_attr", ("/", "arm"), b"\xff\xfe")])
def test_fuzz_session_structure(bases, case, base, mutations):
    check_read_session(_mutated(bases, case, base, mutations))


@given(base=st.sampled_from(["certified", "nominal", "paper"]), mutations=st.lists(ops, min_size=0, max_size=3),
       as_json=st.booleans())
@settings(max_examples=30, **FUZZ)
@example(base="certified", mutations=[("set_attr", ("/", "arm"), b"\xff\xfe")], as_json=False)
@example(base="paper", mutations=[("units", ["mm", "[/]", "rad", "rad"], "vlen")], as_json=False)
@example(base="nominal", mutations=[("set_attr", ("/", "arm"), "[/]")], as_json=False)
def test_fuzz_session_through_cli_inspect(bases, case, base, mutations, as_json):
    path = _mutated(bases, case, base, mutations)
    with np.errstate(over="ignore"):
        expected = check_read_session(path)
        check_cli(["inspect", str(path)] + (["--json"] if as_json else []), expected)


# Corrupt bytes: HDF5 can crash the interpreter on them (B8), so a worker process reads them.
WORKER = r"""
import importlib.util, json, sys, traceback
from pathlib import Path
spec = importlib.util.spec_from_file_location("fuzz_helpers", sys.argv[1])
h = importlib.util.module_from_spec(spec)
spec.loader.exec_module(h)
import numpy as np
for line in sys.stdin:
    if not line.strip():
        sys.stdout.write("{}\n")
        sys.stdout.flush()
        continue
    path = Path(line.rstrip("\n"))
    try:
        with np.errstate(over="ignore"):
            s = h.read_session(path)
        bad, notes = h.session_violations(s, path)
        out = {"kind": "ok", "bad": bad, "notes": notes}
    except h.CcmmaError as exc:
        out = {"kind": "refused", "message": str(exc)}
    except Exception as exc:
        out = {"kind": "error", "type": type(exc).__name__, "message": str(exc)[:300], "known": h.known_bug(exc),
               "traceback": traceback.format_exc()[-3000:]}
    sys.stdout.write(json.dumps(out) + "\n")
    sys.stdout.flush()
"""


class ReaderWorker:
    """read_session in a child process. A crash (signal) is reported; so is a hang: after
    `timeout` s the child gets SIGABRT, and faulthandler prints where it was stuck."""

    def __init__(self, timeout: float = 3.0):
        self.timeout = timeout
        self.proc = None
        self.errlog = None
        self.crashes = self.hangs = 0

    def _start(self):
        self.errlog = tempfile.TemporaryFile()
        self.proc = subprocess.Popen([sys.executable, "-X", "faulthandler", "-c", WORKER, __file__],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self.errlog,
                                     text=True, cwd=ROOT)
        self.proc.stdin.write("\n")          # a warm-up request: the imports are not part of any timeout
        self.proc.stdin.flush()
        self.proc.stdout.readline()

    def _stderr(self) -> str:
        self.errlog.seek(0)
        return self.errlog.read().decode("utf-8", "replace")[-3000:]

    def read(self, path: Path) -> dict:
        if self.proc is None or self.proc.poll() is not None:
            self._start()
        self.proc.stdin.write(f"{path}\n")
        self.proc.stdin.flush()
        ready, _, _ = select.select([self.proc.stdout], [], [], self.timeout)
        if not ready:
            self.proc.send_signal(signal.SIGABRT)
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
            self.proc, self.hangs = None, self.hangs + 1
            return {"kind": "hang", "stderr": self._stderr()}
        line = self.proc.stdout.readline()
        if line:
            return json.loads(line)
        rc = self.proc.wait()
        self.proc, self.crashes = None, self.crashes + 1
        return {"kind": "crash", "returncode": rc, "stderr": self._stderr()}

    def close(self):
        if self.proc is not None and self.proc.poll() is None:
            self.proc.stdin.close()
            self.proc.wait(timeout=30)


@pytest.fixture(scope="module")
def worker():
    w = ReaderWorker()
    yield w
    w.close()


def _in_hdf5(stderr: str) -> bool:
    """faulthandler's stack: the innermost Python frames are h5py, called from session.py."""
    frames = [line for line in stderr.splitlines() if line.strip().startswith("File ")]
    return bool(frames) and "h5py" in frames[0] and any("ccmma_cli/session.py" in f for f in frames)


def check_worker_result(res: dict) -> str:
    kind = res["kind"]
    event(f"read_session (worker): {kind}" + (f" {res['known'][:3]}" if kind == "error" and res["known"] else ""))
    if kind == "crash":
        assert res["returncode"] in (-signal.SIGSEGV, -signal.SIGBUS, -signal.SIGABRT, -signal.SIGFPE) \
            and _in_hdf5(res["stderr"]), f"read_session killed the interpreter: {res}"
        note(f"known bug B8: HDF5 crashed the interpreter (returncode {res['returncode']})")
        return "known"
    if kind == "hang":
        assert _in_hdf5(res["stderr"]), f"read_session hung: {res['stderr']}"
        note("known bug B8: HDF5 loops forever on a corrupt global heap")
        return "known"
    if kind == "error":
        assert res["known"], f"read_session raised {res['type']} (not a CcmmaError): {res['message']}\n" \
                             f"{res['traceback']}"
        note(f"known bug {res['known']}: {res['type']}: {res['message']}")
        return "known"
    if kind == "ok":
        for text in res["notes"]:
            note(text)
        assert not res["bad"], res["bad"]
    return kind


@given(base=st.sampled_from(["certified", "nominal", "paper"]), cut=st.floats(0, 1),
       flips=st.lists(st.tuples(st.floats(0, 1), st.integers(1, 255)), max_size=8), truncate=st.booleans())
@settings(max_examples=140, **FUZZ)
def test_fuzz_session_bytes(bases, case, worker, base, cut, flips, truncate):
    """Truncation at a random offset and random byte flips."""
    data = bytearray(bases[base].read_bytes())
    for where, xor in flips:
        data[min(int(where * len(data)), len(data) - 1)] ^= xor
    if truncate or not flips:
        data = data[: int(cut * len(data))]
    case.write_bytes(bytes(data))
    check_worker_result(worker.read(case))


# =============================================================================== b/c. YAML readers

HUGE_INTS = [10**400, -10**400, 2**1024, 2**64, -2**63 - 1]
leaves = st.one_of(
    st.none(), st.booleans(),
    st.integers(), st.sampled_from(HUGE_INTS + [0, 1, -1, 2, 4, 60]),
    st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([1e308, -1e308, math.nan, math.inf, 0.5]),
    safe_text, st.sampled_from(["ccmma-arm", "ccmma-optimizer", "ccmma-thresholds", "ccmma-expected", "revolute",
                                "prismatic", "yes", "null", "~", "1e3", "0x10", ".inf", "[/]"]),
)
KEYS = ["format", "format_version", "name", "joints", "tool_mm", "description", "assumptions", "type", "l", "d",
        "alpha", "beta", "theta", "range", "range_deg", "bounds", "gsaa", "polish", "identifiability",
        "tolerance", "population", "generations", "cooling", "enabled", "max_position_mean", "max_spat",
        "values", "identified", "calibrate", "seed", "config", "arm", "value", "rtol", "atol"]
keys = st.one_of(st.sampled_from(KEYS), safe_text, st.integers(-3, 3), st.none(), st.booleans())
structures = st.recursive(leaves, lambda kids: st.one_of(st.lists(kids, max_size=4),
                                                         st.dictionaries(keys, kids, max_size=4)), max_leaves=12)


def _paths(doc, prefix=()):
    """Every path (tuple of keys / indices) to a value in a nested dict/list document."""
    out = [prefix]
    if isinstance(doc, dict):
        for k, v in doc.items():
            out += _paths(v, prefix + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            out += _paths(v, prefix + (i,))
    return out


@st.composite
def mutated_docs(draw, valid: dict):
    """The valid document with 1..4 random edits: drop a key, add an unknown key, replace a value
    (at any depth) by a random structure or by a special value, or wrap it in a list."""
    doc = copy.deepcopy(valid)
    for _ in range(draw(st.integers(1, 4))):
        path = draw(st.sampled_from(_paths(doc)))
        action = draw(st.sampled_from(["drop", "add", "replace", "special", "wrap"]))
        if not path:
            if action == "replace":
                doc = draw(structures)
            continue
        parent = doc
        for k in path[:-1]:
            parent = parent[k]
        key = path[-1]
        if action == "drop":
            del parent[key]
        elif action == "add":
            target = parent[key]
            if isinstance(target, dict):
                target[draw(keys)] = draw(structures)
            elif isinstance(target, list):
                target.append(draw(structures))
            else:
                parent[key] = [target, draw(structures)]
        elif action == "replace":
            parent[key] = draw(structures)
        elif action == "special":
            parent[key] = draw(st.sampled_from(HUGE_INTS + [math.nan, math.inf, -math.inf, 1e308, -1e308, 0, -1,
                                                            True, None, "", "1.0", "[/]", [], {}]))
        else:
            parent[key] = [parent[key]]
    return doc


def _dump(doc) -> str:
    try:
        return yaml.safe_dump(doc, sort_keys=False, allow_unicode=True)
    except yaml.YAMLError:
        reject()


def _write(tmp_path: Path, content: str | bytes, name: str = "doc.yaml") -> Path:
    p = tmp_path / name
    if isinstance(content, bytes):
        p.write_bytes(content)
    else:
        p.write_text(content, encoding="utf-8")
    return p


def _check_arm(path: Path) -> str:
    kind, arm = outcome(load_arm, path)
    if kind == "ok":
        assert isinstance(arm, ArmModel) and arm.n_joints >= 1
        assert np.isfinite(arm.nominal).all() and np.isfinite(arm.tool_mm).all()
        assert (arm.ranges[:, 0] < arm.ranges[:, 1]).all()
        assert len(set(arm.joint_names)) == arm.n_joints
        np.testing.assert_array_equal(arm_from_dict(arm.to_dict()).nominal, arm.nominal)
    return kind


def _check_optimizer(path: Path) -> str:
    kind, cfg = outcome(load_optimizer, path)
    if kind == "ok":
        assert isinstance(cfg, OptimizerConfig)
        assert 0 < cfg.gsaa.cooling < 1 and cfg.gsaa.population >= 4 and 0 < cfg.tolerance < 1
        assert all(v > 0 and math.isfinite(v) for v in cfg.bounds.half_widths(1))
        assert optimizer_from_dict(cfg.to_dict()).to_dict() == cfg.to_dict()
    return kind


def _check_thresholds(path: Path) -> str:
    kind, th = outcome(load_thresholds, path)
    if kind == "ok":
        assert isinstance(th, Thresholds)
        assert all(isinstance(v, float) and v > 0 for v in th.active().values())
    return kind


def _golden_violations(doc: dict) -> list[str]:
    """What regress later relies on (regress.measure / compare); [] when all is usable."""
    bad = []
    ident = doc.get("identified")
    if ident is not None and not (isinstance(ident, list) and all(isinstance(v, str) for v in ident)):
        bad.append(f"identified is {ident!r}")
    recipe = doc.get("calibrate") or {}
    seed = recipe.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int):
        bad.append(f"calibrate.seed is {seed!r}")
    for key in ("config", "arm"):
        if recipe.get(key) is not None and not isinstance(recipe.get(key), str):
            bad.append(f"calibrate.{key} is {recipe.get(key)!r}")
    try:
        compare(doc, {name: 0.0 for name in doc["values"]}, [])
    except Exception as exc:
        bad.append(f"compare raised {type(exc).__name__}: {exc}")
    return bad


def _check_golden(path: Path) -> str:
    kind, doc = outcome(read_golden, path)
    if kind == "ok":
        assert not _golden_violations(doc), _golden_violations(doc)
    return kind


@pytest.fixture(scope="module")
def valid_docs():
    return {"arm": yaml.safe_load(ARM_YAML.read_text()), "gsaa": yaml.safe_load(GSAA_YAML.read_text()),
            "golden": yaml.safe_load(GOLDEN.read_text()), "thresholds": dict(THRESHOLDS)}


def test_the_valid_documents_are_accepted(tmp_path, valid_docs):
    assert _check_arm(_write(tmp_path, _dump(valid_docs["arm"]), "a.yaml")) == "ok"
    assert _check_optimizer(_write(tmp_path, _dump(valid_docs["gsaa"]), "o.yaml")) == "ok"
    assert _check_thresholds(_write(tmp_path, _dump(valid_docs["thresholds"]), "t.yaml")) == "ok"
    assert _check_golden(_write(tmp_path, _dump(valid_docs["golden"]), "g.yaml")) == "ok"


@given(data=st.data())
@settings(max_examples=150, **FUZZ)
def test_fuzz_arm_config_mutations(tmp_path, valid_docs, data):
    _check_arm(_write(tmp_path, _dump(data.draw(mutated_docs(valid_docs["arm"])))))


@given(doc=st.one_of(structures, st.dictionaries(keys, structures, max_size=6),
                     st.fixed_dictionaries({"format": st.just("ccmma-arm"), "format_version": st.just(1),
                                            "name": leaves, "joints": st.lists(structures, max_size=4)})))
@settings(max_examples=60, **FUZZ)
def test_fuzz_arm_config_random_structures(tmp_path, doc):
    _check_arm(_write(tmp_path, _dump(doc)))


@given(data=st.data())
@settings(max_examples=100, **FUZZ)
def test_fuzz_optimizer_config_mutations(tmp_path, valid_docs, data):
    _check_optimizer(_write(tmp_path, _dump(data.draw(mutated_docs(valid_docs["gsaa"])))))


@given(data=st.data())
@settings(max_examples=70, **FUZZ)
def test_fuzz_thresholds_mutations(tmp_path, valid_docs, data):
    _check_thresholds(_write(tmp_path, _dump(data.draw(mutated_docs(valid_docs["thresholds"])))))


@given(data=st.data())
@settings(max_examples=80, **FUZZ)
def test_fuzz_golden_mutations(tmp_path, valid_docs, data):
    _check_golden(_write(tmp_path, _dump(data.draw(mutated_docs(valid_docs["golden"])))))


@given(content=st.one_of(st.text(st.characters(exclude_categories=("Cs",)), max_size=200),
                         st.binary(max_size=200)))
@settings(max_examples=80, **FUZZ)
@example(content="format: ccmma-arm\nformat_version: [1\n")
@example(content="\ufeffformat: ccmma-arm\n")
@example(content=b"\xff\xfe\x00f")
def test_fuzz_raw_text_for_every_yaml_reader(tmp_path, content):
    """Random text or bytes (mostly invalid YAML) as the content of each kind of YAML file."""
    path = _write(tmp_path, content)
    for check in (_check_arm, _check_optimizer, _check_thresholds, _check_golden):
        check(path)


YAML_CHECKS = {"arm": _check_arm, "optimizer": _check_optimizer, "thresholds": _check_thresholds,
               "golden": _check_golden}


DEPTHS = st.sampled_from([1, 2, 10, 100, 300, 450, 499, 500, 501, 600, 1000])   # PyYAML's recursion ends ~500


@given(content=st.one_of(DEPTHS.map(lambda n: "[" * n + "]" * n), DEPTHS.map(lambda n: "{a: " * n + "1" + "}" * n),
                         DEPTHS.map(lambda n: "".join(" " * k + "a:\n" for k in range(n)) + " " * n + "a: 1\n")),
       reader=st.sampled_from(sorted(YAML_CHECKS)))
@settings(max_examples=20, **FUZZ)
@example(content="[" * 2000 + "]" * 2000, reader="arm")
def test_fuzz_deeply_nested_yaml(tmp_path, content, reader):
    YAML_CHECKS[reader](_write(tmp_path, content))


# =============================================================================== d. CSV importer

try:
    from ccmma_cli import csvlog
except ImportError:         # the brief: fuzz the CSV importer only if there is one
    csvlog = None
needs_csv = pytest.mark.skipif(csvlog is None, reason="ccmma_cli has no CSV importer (no ccmma_cli/csvlog.py)")
CSV_ARM = load_arm(ARM_YAML)
CSV_HEADER = ["hole", "placement", "time", "z1", "q2", "q3", "q4"]
CELLS = ["", "nan", "NaN", "inf", "-inf", "Infinity", "1e400", "-1e400", "1e308", "1,5", "1.5", "0x10", "1_000",
         " 3 ", "+1", "-0", "-1", "3.0", "2", "0", "7", "1e5", "١٢", "[/]", '"', '""', "a\"b", "9" * 20,
         "1" + "0" * 400, "18446744073709551616", "9223372036854775808", "1000000000000", "𝟙", "1 2", "1e-400"]
csv_cells = st.one_of(st.sampled_from(CELLS), safe_text.filter(lambda s: "\n" not in s and "\r" not in s),
                      st.integers(-10, 20).map(str), st.floats(allow_nan=True, allow_infinity=True).map(repr))
csv_ops = st.one_of(
    st.tuples(st.just("cell"), st.floats(0, 1), st.integers(0, 6), csv_cells),
    st.tuples(st.just("column"), st.integers(0, 6), st.sampled_from(CELLS)),
    st.tuples(st.just("drop_row"), st.floats(0, 1)),
    st.tuples(st.just("dup_row"), st.floats(0, 1)),
    st.tuples(st.just("header"), st.integers(0, 6), st.one_of(st.sampled_from(CSV_HEADER + ["Hole", "q5", "", "[/]"]),
                                                              safe_text)),
    st.tuples(st.just("drop_col"), st.integers(0, 6)),
    st.tuples(st.just("extra_cell"), st.floats(0, 1)),
    st.tuples(st.just("line"), st.floats(0, 1), st.sampled_from(["", " ", "#c", ",,,", '"', "\x00", "\ufeff",
                                                                 "a" * 200_000])),
)


def _csv_rows() -> list[list[str]]:
    """2 placements x 3 holes x 3 samples of plausible readings (revolute in degrees)."""
    rng = np.random.default_rng(3)
    rows = []
    for p in range(2):
        for hole in range(3):
            for _ in range(3):
                rows.append([str(hole), str(p), repr(float(len(rows))), repr(float(rng.uniform(-300, 300))),
                             *(repr(float(v)) for v in rng.uniform(-140, 140, 3))])
    return rows


def _csv_text(mutations, delimiter: str, crlf: bool, bom: bool) -> tuple[str, list[str]]:
    """The CSV text and the list of hole cells as written (for the known-bug check)."""
    header, rows = list(CSV_HEADER), _csv_rows()
    extra_lines = []
    for op in mutations:
        kind = op[0]
        if kind == "cell" and rows:
            r = rows[min(int(op[1] * len(rows)), len(rows) - 1)]
            if op[2] < len(r):
                r[op[2]] = op[3]
        elif kind == "column":
            for r in rows:
                if op[1] < len(r):
                    r[op[1]] = op[2]
        elif kind == "drop_row" and rows:
            rows.pop(min(int(op[1] * len(rows)), len(rows) - 1))
        elif kind == "dup_row" and rows:
            rows.append(list(rows[min(int(op[1] * len(rows)), len(rows) - 1)]))
        elif kind == "header" and op[1] < len(header):
            header[op[1]] = op[2]
        elif kind == "drop_col" and op[1] < len(header):
            header.pop(op[1])
            for r in rows:
                if op[1] < len(r):
                    r.pop(op[1])
        elif kind == "extra_cell" and rows:
            rows[min(int(op[1] * len(rows)), len(rows) - 1)].append("1")
        elif kind == "line":
            extra_lines.append((op[1], op[2]))
    lines = [delimiter.join(header)] + [delimiter.join(r) for r in rows]
    for where, text in extra_lines:
        lines.insert(min(int(where * len(lines)), len(lines)), text)
    hole_col = header.index("hole") if "hole" in header else None
    holes = [r[hole_col] for r in rows if hole_col is not None and hole_col < len(r)]
    text = ("\r\n" if crlf else "\n").join(lines) + "\n"
    return ("\ufeff" + text if bom else text), holes


@needs_csv
@given(mutations=st.lists(csv_ops, max_size=4), delimiter=st.sampled_from([",", ";", "\t", "|", " "]),
       read_delimiter=st.sampled_from(["same", "same", None, "tab", ",", ";", "", ",,", "1", "."]),
       decimal=st.sampled_from([".", ".", ",", "x"]), angle_unit=st.sampled_from(["deg", "deg", "rad", "grad"]),
       pitch_mm=st.sampled_from([100.0, 100.0, 5, 0.0, -1.0, math.nan, math.inf, 1e308]),
       n_holes=st.sampled_from([None, None, 0, 1, 2, 3, 10]), crlf=st.booleans(), bom=st.booleans())
@settings(max_examples=150, **FUZZ)
@example(mutations=[("column", 0, "1" + "0" * 400)], delimiter=",", read_delimiter="same", decimal=".",
         angle_unit="deg", pitch_mm=100.0, n_holes=None, crlf=False, bom=False)
def test_fuzz_csv_log(tmp_path, mutations, delimiter, read_delimiter, decimal, angle_unit, pitch_mm, n_holes,
                      crlf, bom):
    text, holes = _csv_text(mutations, delimiter, crlf, bom)
    path = _write(tmp_path, text, "log.csv")
    used = delimiter if read_delimiter == "same" else read_delimiter
    with np.errstate(over="ignore", invalid="ignore"):
        kind, s = outcome(csvlog.read_csv_log, path, CSV_ARM, angle_unit=angle_unit, delimiter=used,
                          decimal=decimal, pitch_mm=pitch_mm, n_holes=n_holes)
    if kind == "ok":
        bad, notes = session_violations(s)
        for text in notes:
            note(text)
        assert not bad, (bad, holes)
        assert s.arm_name == CSV_ARM.name and s.n_joints == CSV_ARM.n_joints


@needs_csv
@given(mutations=st.lists(csv_ops, max_size=3), args=st.sampled_from(
    [[], ["--angle-unit", "rad"], ["--decimal", ","], ["--delimiter", ";"], ["--delimiter", "tab"],
     ["--holes", "3"], ["--pitch-mm", "1e308"], ["--delimiter", "[/]"]]))
@settings(max_examples=25, **FUZZ)
@example(mutations=[("header", 3, "[/]")], args=[])
def test_fuzz_csv_through_cli_import(tmp_path, mutations, args):
    text, holes = _csv_text(mutations, ",", False, False)
    path = _write(tmp_path, text, "log.csv")
    out = tmp_path / "s.h5"
    out.unlink(missing_ok=True)
    r = check_cli(["import-csv", str(path), "-o", str(out), "--arm", "ccmma-4dof", "--angle-unit", "deg",
                   "--force", *args])
    if r.exit_code == 0:
        with np.errstate(over="ignore"):
            check_read_session(out)
    else:
        assert not out.exists() or r.exception is not None


# =============================================================================== bugs found by this suite
# Each was a reproducer marked xfail(strict=True); those fixed since are plain regression tests now.

def _small(tmp_path: Path, **attrs) -> Path:
    path = write_session(tmp_path / "s.h5", _small_session(False))
    with h5py.File(path, "r+") as f:
        for key, value in attrs.items():
            f["board"].attrs[key] = value
    return path


def _invoke_ok(args) -> None:
    """The CLI ends in exit 0 or 2 without an uncaught exception."""
    r = invoke(args)
    assert r.exception is None or isinstance(r.exception, SystemExit), repr(r.exception)
    assert r.exit_code in (0, 2) and "Traceback" not in r.output


# regression test for bug B1: session.py read_session allocates np.zeros((n_holes, 3)) from the file's /board
#   attr n_holes: 2**62 -> ValueError, 10**12 -> MemoryError, not SessionError (found by this suite; fixed)
@pytest.mark.parametrize("n_holes", [2**62, 10**12])
def test_bug_huge_n_holes_is_a_session_error(tmp_path, n_holes):
    path = _small(tmp_path, n_holes=np.int64(n_holes))
    with pytest.raises(CcmmaError):
        read_session(path)


# regression test for bug B1 through the CLI: 'ccmma inspect' on a session whose /board attr n_holes is 2**62
#   ends in a ValueError traceback, exit 1 (found by this suite; fixed)
def test_bug_huge_n_holes_through_inspect(tmp_path):
    _invoke_ok(["inspect", _small(tmp_path, n_holes=np.int64(2**62))])


# regression test for bug B2: session.py accepts pitch_mm=1e308 (finite) and computes board positions k*pitch
#   that overflow to inf (RuntimeWarning) (found by this suite; fixed)
def test_bug_pitch_overflow_gives_finite_board_positions(tmp_path):
    path = _small(tmp_path, pitch_mm=np.float64(1e308))
    with np.errstate(over="ignore"):
        kind, s = outcome(read_session, path)
    assert kind == "refused" or np.isfinite(s.board_positions_mm).all()


# regression test for bug B3: session.py: a uint64 /placement value >= 2**63 passes the '< 0' check and
#   astype(int64) turns it negative (found by this suite; fixed)
def test_bug_uint64_placement_wraps_negative(tmp_path):
    path = write_session(tmp_path / "s.h5", _small_session(False))
    with h5py.File(path, "r+") as f:
        p = f["placement"][()].astype(np.uint64) + np.uint64(2**63)
        del f["placement"]
        f["placement"] = p
    kind, s = outcome(read_session, path)
    assert kind == "refused" or (s.placement >= 0).all()


# regression test for bug B4: arm.py load_yaml catches yaml.YAMLError only; deeply nested YAML raises
#   RecursionError in every YAML reader (found by this suite; fixed)
@pytest.mark.parametrize("reader", [load_arm, load_optimizer, load_thresholds, read_golden])
def test_bug_deeply_nested_yaml_is_a_config_error(tmp_path, reader):
    path = _write(tmp_path, "[" * 2000 + "]" * 2000)
    with pytest.raises(CcmmaError):
        reader(path)


# regression test for bug B5: an integer beyond float range (1 followed by 400 zeros) raises
#   OverflowError/TypeError instead of ConfigError (found by this suite; fixed)
@pytest.mark.parametrize("reader,text", [
    (load_arm, ARM_YAML.read_text().replace("l: 100.0", "l: 1" + "0" * 400)),
    (load_optimizer, GSAA_YAML.read_text().replace("l_mm: 1.0", "l_mm: 1" + "0" * 400)),
    (load_thresholds, "format: ccmma-thresholds\nformat_version: 1\nmax_spat: 1" + "0" * 400 + "\n"),
], ids=["arm", "optimizer", "thresholds"])
def test_bug_huge_integer_is_a_config_error(tmp_path, reader, text):
    path = _write(tmp_path, text)
    with pytest.raises(CcmmaError):
        reader(path)


# regression test for bug B6: regress.read_golden does not check the types of identified,
#   calibrate.seed/config/arm or huge values; regress then crashes (TypeError/ValueError/OverflowError)
#   instead of a ConfigError (found by this suite; fixed)
@pytest.mark.parametrize("edit", [
    lambda d: d.update(identified=5),
    lambda d: d["calibrate"].update(seed="abc"),
    lambda d: d["calibrate"].update(config=5),
    lambda d: d["values"]["before.position.max"].update(value=10**400),
], ids=["identified", "seed", "config", "value"])
def test_bug_golden_file_fields_are_checked(tmp_path, edit):
    doc = yaml.safe_load(GOLDEN.read_text())
    edit(doc)
    _check_golden(_write(tmp_path, _dump(doc)))


# regression test for bug B7: 'ccmma inspect' on a session whose /arm attr holds non-UTF-8 bytes (h5py returns
#   a str with surrogate escapes) crashes with UnicodeEncodeError while printing the arm name (found by this
#   suite; fixed)
def test_bug_undecodable_arm_name_through_inspect(tmp_path):
    path = write_session(tmp_path / "s.h5", _small_session(False))
    with h5py.File(path, "r+") as f:
        f.attrs["arm"] = b"\xff\xfe"
    _invoke_ok(["inspect", path])


# Byte flips. A sweep of every single-byte flip (x ^ 0x01 and x ^ 0xFF) of the file write_session
# made before commit "session files: checksummed headers, fixed-length strings" gave, of 20,848
# flipped files, 17,683 valid sessions, 1,405 SessionErrors, ~1,700 other exceptions (RuntimeError,
# KeyError, ValueError, TypeError, UnicodeDecodeError; now all SessionError), 27 hangs and 6
# segfaults inside libhdf5 (variable-length strings in the global heap). Since then write_session
# uses libver v110 (checksummed object headers) and fixed-length string attributes: a sweep of all
# 22,528 flips of the new layout gave 18,482 valid sessions, 4,046 SessionErrors, nothing else.
# This test repeats a sample of that sweep. (Files written by other tools can still crash libhdf5.)
FLIP_STRIDE = 29


def test_flipped_bytes_of_a_session_never_crash_hang_or_escape(tmp_path, worker):
    base = write_session(tmp_path / "base.h5", _small_session(True), angle_unit="deg")
    data = base.read_bytes()
    outcomes = collections.Counter()
    for offset in range(0, len(data), FLIP_STRIDE):
        for xor in (0x01, 0xFF):
            flipped = bytearray(data)
            flipped[offset] ^= xor
            path = tmp_path / "flip.h5"
            path.write_bytes(bytes(flipped))
            res = worker.read(path)
            outcomes[res["kind"]] += 1
            assert res["kind"] in ("ok", "refused"), (offset, xor, res)
    assert outcomes["refused"] > 0 and sum(outcomes.values()) >= 2 * (len(data) // FLIP_STRIDE)


# regression test for bug B9: 'ccmma inspect' prints the session path and its arm name with rich markup on: an
#   arm attr '[/]' crashes with MarkupError (traceback, exit 1); a file named '[bold]s.h5' is shown as 's.h5'
#   (found by this suite; fixed)
@pytest.mark.parametrize("what", ["arm-attr", "file-name"])
def test_bug_markup_in_inspect_header(tmp_path, what):
    path = write_session(tmp_path / ("[bold]s.h5" if what == "file-name" else "s.h5"), _small_session(False))
    if what == "arm-attr":
        with h5py.File(path, "r+") as f:
            f.attrs["arm"] = "[/]"
        _invoke_ok(["inspect", path])
    else:
        r = invoke(["inspect", path])
        assert r.exit_code == 0 and "[bold]s.h5" in r.output, r.output[:200]


@needs_csv
# regression test for bug C1/C2/C3: csvlog.read_csv_log: a hole cell beyond float range -> OverflowError; >=
#   2**63 -> accepted as a negative hole; 10**12 (3 rows) -> MemoryError allocating the board (found by this
#   suite; fixed)
@pytest.mark.parametrize("hole", ["1" + "0" * 400, str(2**63), str(10**12)], ids=["1e400", "2**63", "1e12"])
def test_bug_csv_huge_hole_index(tmp_path, hole):
    path = _write(tmp_path, "hole,z1,q2,q3,q4\n" + f"{hole},1,0.1,0.2,0.3\n" * 3, "log.csv")
    with np.errstate(invalid="ignore"):
        kind, s = outcome(csvlog.read_csv_log, path, CSV_ARM)
    assert kind in ("ok", "refused"), s
    assert kind == "refused" or (s.hole >= 0).all()


@needs_csv
# regression test for bug C4: csvlog.read_csv_log accepts pitch_mm=1e308 (finite) and builds board positions
#   k*pitch that overflow to inf (as B2 in the session reader) (found by this suite; fixed)
def test_bug_csv_pitch_overflow(tmp_path):
    path = _write(tmp_path, "hole,z1,q2,q3,q4\n" + "0,1,0.1,0.2,0.3\n" * 3, "log.csv")
    with np.errstate(over="ignore"):
        kind, s = outcome(csvlog.read_csv_log, path, CSV_ARM, pitch_mm=1e308, n_holes=3)
    assert kind == "refused" or np.isfinite(s.board_positions_mm).all()
