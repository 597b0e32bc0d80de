"""Trust: a user's files are never lost, and a wrong calibration is never called a success.

One test per finding of the trust review, through the command line in a subprocess (the way a user
meets them), plus the refusals campaign, the ENOSPC sweep and the no-false-alarm count. Each test
states the finding it guards in its first line.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
import yaml
from cliutil import copy_folder

from ccmma_cli.arm import load_arm
from ccmma_cli.csvlog import write_csv_log
from ccmma_cli.session import read_session

ROOT = Path(__file__).resolve().parent.parent
SAMPLES = ROOT / "sample_sessions"
PAPER = SAMPLES / "paper-table2.h5"
ENV = {k: v for k, v in os.environ.items() if k not in ("CCMMA_DEBUG", "FORCE_COLOR", "TTY_INTERACTIVE")}
ENV["OPENBLAS_NUM_THREADS"] = "1"


def ccmma(cwd: Path, *args, env=None, timeout: float = 180) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ccmma_cli", *map(str, args)], cwd=cwd, env=env or ENV,
                          capture_output=True, text=True, timeout=timeout)


# A child that runs ccmma with one fault injected (CCMMA_TEST_FAULT), as tests/test_faults.py does:
#   fsync-enospc           every os.fsync raises ENOSPC (the disk filled while the output was written)
#   kill-after-mkstemp     SIGKILL right after the first temporary file is created
#   replace-session-after-read   the session file is replaced by another one as soon as it has been read
#   grow-session-during-read     the session file is appended to while it is being read
INJECT = r"""
import errno, os, shutil, signal, sys, tempfile
fault = os.environ["CCMMA_TEST_FAULT"]
if fault == "fsync-enospc":
    def fsync(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    os.fsync = fsync
if fault == "kill-after-mkstemp":
    _mkstemp = tempfile.mkstemp
    def mkstemp(*args, **kwargs):
        out = _mkstemp(*args, **kwargs)
        os.kill(os.getpid(), signal.SIGKILL)
    tempfile.mkstemp = mkstemp
if fault in ("replace-session-after-read", "grow-session-during-read"):
    from ccmma_cli import session as session_mod
    other = os.environ["CCMMA_TEST_OTHER"]
    if fault == "replace-session-after-read":
        _read = session_mod.read_session
        def read_session(path):
            s = _read(path)
            shutil.copyfile(other, str(path) + ".new")
            os.replace(str(path) + ".new", path)
            return s
        session_mod.read_session = read_session
    else:
        # a writer still at work: the file grows while its bytes are read
        class Growing:
            def __init__(self, fh):
                self.fh = fh
            def __enter__(self):
                return self
            def __exit__(self, *exc):
                self.fh.close()
            def __getattr__(self, name):
                return getattr(self.fh, name)
            def read(self, *args):
                data = self.fh.read(*args)
                if not args:        # the read of the whole file, not the signature's
                    with open(self.fh.name, "ab") as out:
                        out.write(b"appended while it was read")
                return data
        def growing_open(p, mode="r", *a, **k):
            fh = open(p, mode, *a, **k)
            return Growing(fh) if mode == "rb" else fh
        session_mod.open = growing_open
from ccmma_cli.cli import main
sys.argv[0] = "ccmma"
main()
"""


def ccmma_with_fault(cwd: Path, fault: str, *args, **extra_env) -> subprocess.CompletedProcess:
    env = {**ENV, "CCMMA_TEST_FAULT": fault, **extra_env}
    return subprocess.run([sys.executable, "-c", INJECT, *map(str, args)], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=180)


def digest(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def snapshot(*paths: Path) -> dict:
    return {str(p): digest(p) for p in paths}


def refused(r: subprocess.CompletedProcess, *fragments: str) -> None:
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    text = " ".join(r.stderr.split())
    assert "Traceback" not in r.stderr, r.stderr
    for f in fragments:
        assert f in text, (f, text)


def implausible(r: subprocess.CompletedProcess, cause: str) -> None:
    assert r.returncode == 1, (r.returncode, r.stdout, r.stderr)
    assert "Traceback" not in r.stderr
    assert "IMPLAUSIBLE:" in r.stderr and cause in r.stderr, r.stderr


@pytest.fixture(scope="module")
def lab(tmp_path_factory) -> Path:
    """A folder as a user has it: a session, its calibration, a CSV log, an errors file, an arm
    config and a note of their own."""
    d = tmp_path_factory.mktemp("lab")
    shutil.copyfile(PAPER, d / "s.h5")
    shutil.copyfile(ROOT / "configs" / "ccmma-4dof.yaml", d / "a.yaml")
    (d / "e.yaml").write_text("errors:\n  - {l: 0.0}\n  - {l: 0.1}\n  - {d: 0.05}\n  - {l: -0.1}\n")
    (d / "notes.txt").write_text("my notes, not ccmma's\n")
    write_csv_log(d / "log.csv", read_session(PAPER), load_arm("ccmma-4dof"), angle_unit="deg")
    r = ccmma(d, "calibrate", "s.h5", "-o", "C", "-q")
    assert r.returncode == 0, r.stderr
    return d


@pytest.fixture()
def work(lab, tmp_path) -> Path:
    return copy_folder(lab, tmp_path)


# ------------------------------------------------------------------------------------- data loss

def test_1_report_force_never_deletes_a_folder_of_recordings(work):
    """Finding 1: `report d/s.cal.h5 -o d --force` deleted d with the session and the user's notes."""
    before = snapshot(*(p for p in work.iterdir() if p.is_file()))
    refused(ccmma(work.parent, "report", "work/C.h5", "-o", "work", "--force"), "holds the input")
    sub = work / "sub"
    sub.mkdir()
    refused(ccmma(sub, "report", "../C.h5", "-o", "../sub", "--force"), "current folder")
    refused(ccmma(work, "report", "C.h5", "-o", ".", "--force"), "current folder")
    (work / "mine").mkdir()
    (work / "mine" / "x.txt").write_text("x")
    refused(ccmma(work, "report", "C.h5", "-o", "mine", "--force"), "not a report folder")
    assert snapshot(*(p for p in work.iterdir() if p.is_file())) == before
    assert (work / "mine" / "x.txt").read_text() == "x"
    assert not [p for p in work.rglob(".ccmma-tmp-*")]


def test_1_report_force_replaces_only_its_own_report(work):
    """Finding 1, the other half: --force still replaces an earlier report, and refuses one a person added to."""
    r = ccmma(work, "report", "C.h5", "-o", "rep", "-q")
    assert r.returncode == 0, r.stderr
    assert (work / "rep" / ".ccmma-report").is_file() and (work / "rep" / "index.html").is_file()
    r = ccmma(work, "report", "C.h5", "-o", "rep", "--force", "-q")
    assert r.returncode == 0, r.stderr
    (work / "rep" / "my-annotations.txt").write_text("keep me")
    refused(ccmma(work, "report", "C.h5", "-o", "rep", "--force"), "my-annotations.txt")
    assert (work / "rep" / "my-annotations.txt").read_text() == "keep me"


@pytest.mark.parametrize("args", [
    ("calibrate", "s.h5", "-o", "s", "--force"),
    ("calibrate", "s.h5", "-o", "./s.h5", "--force"),
    ("measure", "C.yaml", "log.csv", "-o", "log.csv", "--force", "--angle-unit", "deg"),
    ("measure", "C.yaml", "s.h5", "-o", "C.yaml", "--force"),
    ("measure", "C.yaml", "s.h5", "-o", "C.h5", "--force"),
    ("import-csv", "log.csv", "-o", "log.csv", "--arm", "ccmma-4dof", "--force"),
    ("import-csv", "log.csv", "-o", "a.yaml", "--arm", "a.yaml", "--force"),
    ("simulate", "--errors", "e.yaml", "-o", "e.yaml", "--force"),
    ("simulate", "--arm", "a.yaml", "-o", "a.yaml", "--force"),
], ids=lambda a: " ".join(a))
def test_2_force_never_overwrites_an_input(work, args):
    """Finding 2: --force overwrote the command's own inputs."""
    before = snapshot(*(p for p in work.iterdir() if p.is_file()))
    refused(ccmma(work, *args), "never writes over an input")
    assert snapshot(*(p for p in work.iterdir() if p.is_file())) == before


def test_2_force_replaces_only_an_output_of_the_same_kind(work):
    """Finding 2: --force is for a previous output, not for any file that happens to have the name."""
    (work / "mine.yaml").write_text("my: own file\n")
    before = snapshot(work / "notes.txt", work / "mine.yaml")
    refused(ccmma(work, "simulate", "-o", "notes.txt", "--force"), "not a session simulated by ccmma")
    refused(ccmma(work, "calibrate", "s.h5", "-o", "mine", "--force", "-q"), "not a ccmma calibration file")
    refused(ccmma(work, "measure", "C.yaml", "s.h5", "-o", "notes.txt", "--force"), "not a points file")
    assert snapshot(work / "notes.txt", work / "mine.yaml") == before


def test_3_leftover_temp_files_of_a_killed_run_are_removed_later(work):
    """Finding 3: a SIGKILLed measure left .ccmma-tmp-* files that no later run removed."""
    r = ccmma_with_fault(work, "kill-after-mkstemp", "measure", "C.yaml", "s.h5", "-o", "p.csv")
    assert r.returncode == -9
    left = list(work.glob(".ccmma-tmp-*"))
    assert len(left) == 1 and re.match(r"\.ccmma-tmp-\d+-", left[0].name), left
    r = ccmma(work, "measure", "C.yaml", "s.h5", "-o", "p.csv", "-q")
    assert r.returncode == 0, r.stderr
    assert not list(work.glob(".ccmma-tmp-*"))


# ------------------------------------------------------------------------ wrong calibrations

def test_4_wrong_board_pitch_is_implausible(work):
    """Finding 4: a 100 mm board imported as 101.6 mm gave l2 = +9.77 mm and "1973x", exit 0."""
    r = ccmma(work, "import-csv", "log.csv", "-o", "p.h5", "--arm", "ccmma-4dof", "--angle-unit", "deg",
              "--pitch-mm", "101.6", "-q")
    assert r.returncode == 0, r.stderr
    r = ccmma(work, "calibrate", "p.h5", "-o", "P", "-q")
    implausible(r, "board pitch")
    doc = yaml.safe_load((work / "P.yaml").read_text())          # written for inspection
    assert doc["plausible"] is False
    assert {c["name"] for c in doc["checks"] if c["verdict"] == "fail"} >= {"search_box", "length_fraction"}
    match = re.search(r"(\d+\.?\d*) mm would match", " ".join(r.stderr.split()))
    assert match and abs(float(match.group(1)) - 100.0) < 0.5, r.stderr   # the board's real pitch
    # every later consumer refuses it, unless told
    refused(ccmma(work, "measure", "P.yaml", "s.h5", "-o", "pts.csv"), "IMPLAUSIBLE", "--allow-implausible")
    refused(ccmma(work, "verify", "P.yaml", "s.h5"), "IMPLAUSIBLE")
    refused(ccmma(work, "report", "P.h5", "-o", "rep"), "IMPLAUSIBLE")
    assert ccmma(work, "measure", "P.yaml", "s.h5", "-o", "pts.csv", "--allow-implausible", "-q").returncode == 0


def test_5_radians_imported_as_degrees_is_implausible(work):
    """Finding 5: radian readings imported with --angle-unit deg gave l2 = +19,370 mm, exit 0, no warning."""
    write_csv_log(work / "rad.csv", read_session(PAPER), load_arm("ccmma-4dof"), angle_unit="rad")
    r = ccmma(work, "import-csv", "rad.csv", "-o", "r.h5", "--arm", "ccmma-4dof", "--angle-unit", "deg", "-q")
    assert r.returncode == 0, r.stderr
    implausible(ccmma(work, "calibrate", "r.h5", "-o", "R", "-q"), "angle unit")


def test_6_two_hole_session_is_implausible(work):
    """Finding 6: a 2-hole session reported "length error after 0.0000 mm" and 768x."""
    r = ccmma(work, "simulate", "--holes", "2", "-o", "two.h5", "-q")
    assert r.returncode == 0, r.stderr
    implausible(ccmma(work, "calibrate", "two.h5", "-o", "T", "-q"), "too few holes")


def test_7_encoder_zeros_far_off_give_the_in_box_table(work):
    """Finding 7: from large encoder offsets the unbounded LM ended on l4 -> -l4 with theta4 + pi, or alpha/beta
    turned by pi. With a +-pi theta box the result must be the in-box table, near the truth."""
    (work / "zeros.yaml").write_text("errors:\n  - {}\n  - {theta: 0.5}\n  - {theta: -2.6, l: 0.1}\n"
                                     "  - {theta: -1.7, l: -0.2}\n")
    (work / "wide.yaml").write_text("format: ccmma-optimizer\nformat_version: 1\nbounds: {theta_rad: 3.14159265}\n")
    assert ccmma(work, "simulate", "--errors", "zeros.yaml", "-o", "z.h5", "--placement", "700,-450,0,90",
                 "--placement", "650,-300,150,60,15", "-q").returncode == 0
    r = ccmma(work, "calibrate", "z.h5", "--config", "wide.yaml", "-o", "Z", "-q")
    assert r.returncode == 0, r.stderr
    doc = yaml.safe_load((work / "Z.yaml").read_text())
    for j, row in enumerate(doc["errors"]):
        assert -np.pi < row["theta"] <= np.pi and abs(row["alpha"]) < 0.1 and abs(row["beta"]) < 0.1, (j, row)
        assert abs(row["l"]) < 1.0 and abs(row["d"]) < 1.0, (j, row)
    assert doc["plausible"] is True
    # with the default box (theta +-0.01) the same arm cannot be represented: the fit still reaches the
    # floor, and says where it left the box, with no l4 -> -l4 alias in the table
    r = ccmma(work, "calibrate", "z.h5", "-o", "Zd", "-q")
    implausible(r, "the search box")
    doc = yaml.safe_load((work / "Zd.yaml").read_text())
    assert all(abs(row["l"]) < 1.0 and abs(row["alpha"]) < 0.1 and abs(row["beta"]) < 0.1 for row in doc["errors"])


def test_8_provenance_is_the_hash_of_the_bytes_fitted(work, tmp_path):
    """Finding 8: the SHA-256 was computed after the fit by reading the file again."""
    fitted = digest(work / "s.h5")
    other = SAMPLES / "paper-outliers.h5"
    r = ccmma_with_fault(work, "replace-session-after-read", "calibrate", "s.h5", "-o", "H", "-q",
                         CCMMA_TEST_OTHER=str(other))
    assert r.returncode == 0, r.stderr
    assert digest(work / "s.h5") == digest(other)             # the file was replaced during the run
    assert yaml.safe_load((work / "H.yaml").read_text())["session"]["sha256"] == fitted
    shutil.copyfile(PAPER, work / "g.h5")
    r = ccmma_with_fault(work, "grow-session-during-read", "calibrate", "g.h5", "-o", "G", "-q",
                         CCMMA_TEST_OTHER=str(other))
    refused(r, "changed while it was being read")


def test_9_every_reader_refuses_a_mismatched_pair(work):
    """Finding 9: measure and report used a NAME.yaml and NAME.h5 of different calibrations silently."""
    assert ccmma(work, "calibrate", "s.h5", "-o", "D", "--seed", "5", "--config", "gsaa", "-q",
                 "--no-polish").returncode == 0
    shutil.copyfile(work / "D.h5", work / "C.h5")               # C.yaml beside D's h5
    for args in (("measure", "C.yaml", "s.h5", "-o", "p.csv"), ("measure", "C.h5", "s.h5", "-o", "p.csv"),
                 ("report", "C.h5", "-o", "rep"), ("verify", "C.yaml")):
        refused(ccmma(work, *args), "C.yaml and C.h5 hold different calibrations")


def _golden_folder(work: Path) -> Path:
    g = work / "golden"
    g.mkdir()
    shutil.copyfile(PAPER, g / "s.h5")
    r = ccmma(g, "regress", ".", "--update", "-q")
    assert r.returncode == 0, r.stderr
    return g


def test_10_golden_files_duplicate_keys_and_what_a_person_wrote(work):
    """Finding 10: a duplicated key under values: was dropped silently; --update deleted comments."""
    g = _golden_folder(work)
    path = g / "s.expected.yaml"
    text = path.read_text()
    doc = yaml.safe_load(text)
    name, spec = next(iter(doc["values"].items()))
    dup = text.replace("values:\n", f"values:\n  {name}: {{value: 1.0e+9, rtol: 0.0, atol: 0.0}}\n", 1)
    path.write_text(dup)
    refused(ccmma(g, "regress", "."), "given twice", name)
    # --update keeps the comment block at the top and the notes field; atol 1e-5 (YAML 1.1: a string) is a number
    doc["notes"] = "re-recorded after the encoder swap, 2026-11"
    doc["values"][name] = {"value": spec["value"], "rtol": 0.5, "atol": "ATOL"}
    text = yaml.safe_dump(doc, sort_keys=False).replace("atol: ATOL", "atol: 1e-5")
    path.write_text("# golden of the paper session: do not loosen\n# owner: the metrology lab\n" + text)
    r = ccmma(g, "regress", ".")
    assert r.returncode == 0, r.stderr
    r = ccmma(g, "regress", ".", "--update", "-q")
    assert r.returncode == 0, r.stderr
    new = path.read_text()
    assert new.startswith("# golden of the paper session: do not loosen\n# owner: the metrology lab\n")
    again = yaml.safe_load(new)
    assert again["notes"].startswith("re-recorded after the encoder swap")
    assert again["values"][name]["atol"] == 1e-5 and again["values"][name]["rtol"] == 0.5


# --------------------------------------------------------------------- tracebacks and unclear

@pytest.fixture()
def tiny_disk(tmp_path):
    """A 600 kB tmpfs (root only): a real ENOSPC."""
    mnt = tmp_path / "disk"
    mnt.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=600k", "tmpfs", str(mnt)], capture_output=True)
    if r.returncode != 0:
        pytest.skip("cannot mount a tmpfs here (needs root)")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", str(mnt)], capture_output=True)


def _writers(src: Path, out: Path) -> list[tuple]:
    """Every writing command, writing into `out`, with inputs in `src`."""
    return [
        ("simulate", "--poses-per-hole", "400", "-o", out / "sim.h5"),
        ("import-csv", src / "log.csv", "-o", out / "imp.h5", "--arm", "ccmma-4dof", "--angle-unit", "deg"),
        ("calibrate", src / "s.h5", "-o", out / "cal"),
        ("measure", src / "C.yaml", src / "s.h5", "-o", out / "pts.csv"),
        ("report", src / "C.h5", "-o", out / "rep"),
    ]


def test_11_a_full_disk_is_one_paragraph_and_leaves_nothing(work, tiny_disk):
    """Finding 11: ENOSPC gave a raw h5py/OSError traceback in all five writing commands."""
    filler = tiny_disk / "filler"
    with open(filler, "wb") as fh:       # leave ~8 kB: too little for any of the outputs
        fh.write(b"\0" * (592 * 1024))
    for args in _writers(work, tiny_disk):
        r = ccmma(work, *args, "-q")
        refused(r, "No space left on device", "nothing was written")
        assert sorted(p.name for p in tiny_disk.iterdir()) == ["filler"], (args, list(tiny_disk.iterdir()))


def test_11_an_injected_oserror_while_writing_is_one_paragraph(work):
    """Finding 11, on any file system: every os.fsync fails with ENOSPC."""
    out = work / "out"
    out.mkdir()
    for args in _writers(work, out):
        if args[0] == "report":
            continue            # the report folder is renamed into place, not fsynced file by file
        r = ccmma_with_fault(work, "fsync-enospc", *args, "-q")
        refused(r, "No space left on device", "nothing was written")
        assert not list(out.iterdir()), (args, list(out.iterdir()))


def test_11_an_output_that_is_a_folder_means_write_inside_it(work):
    """Finding 11: an output path that was an existing folder gave IsADirectoryError with --force."""
    (work / "out").mkdir()
    r = ccmma(work, "simulate", "-o", "out", "--force", "-q")
    assert r.returncode == 0, r.stderr
    r = ccmma(work, "measure", "C.yaml", "s.h5", "-o", "out", "--force", "-q")
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in (work / "out").iterdir()) == ["s.points.csv", "simulated.h5"]


def test_12_regress_update_skips_non_sessions_and_writes_nothing_on_failure(work):
    """Finding 12: regress --update stopped at the first .h5 that was not a session, after writing some goldens."""
    g = _golden_folder(work)
    shutil.copyfile(work / "C.h5", g / "s.calib.h5")
    r = ccmma(g, "regress", ".", "--update")
    assert r.returncode == 0, r.stderr
    assert "skipped" in r.stderr and "s.calib.h5" in r.stderr
    shutil.copyfile(PAPER, g / "a.h5")
    shutil.copyfile(PAPER, g / "b.h5")
    (g / "b.expected.yaml").write_text("format: ccmma-expected\nformat_version: 1\nvalues: {x: {value: 1}}\n")
    before = snapshot(*g.glob("*.yaml"))
    refused(ccmma(g, "regress", ".", "--update"), "b.expected.yaml")
    assert snapshot(*g.glob("*.yaml")) == before and not (g / "a.expected.yaml").exists()


def test_13_unclear_behaviours(work):
    """Finding 13: -o results/ wrote hidden results/.yaml; atol 1e-5 refused; inspect of an unknown arm said nothing."""
    (work / "results").mkdir()
    r = ccmma(work, "calibrate", "s.h5", "-o", "results/", "-q")
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in (work / "results").iterdir()) == ["s.calib.h5", "s.calib.yaml"]
    with h5py.File(work / "s.h5", "a") as f:
        del f.attrs["arm"]
        f.attrs.create("arm", np.array(b"someone-elses-arm", dtype=h5py.string_dtype("utf-8", 17)))
    r = ccmma(work, "inspect", "s.h5")
    assert r.returncode == 0, r.stderr
    assert "not among the arm configs" in r.stderr and "q1" in r.stdout


# ------------------------------------------------------------------------------- the campaign

COMMANDS = {
    # command: (args with {out} for the output, the inputs it reads)
    "simulate": (("simulate", "--arm", "{a.yaml}", "--errors", "{e.yaml}", "--poses-per-hole", "5", "-o", "{out}"),
                 ("a.yaml", "e.yaml")),
    "import-csv": (("import-csv", "{log.csv}", "--arm", "{a.yaml}", "--angle-unit", "deg", "-o", "{out}"),
                   ("log.csv", "a.yaml")),
    "calibrate": (("calibrate", "{s.h5}", "--arm", "{a.yaml}", "--no-polish", "-o", "{out}"), ("s.h5", "a.yaml")),
    "measure": (("measure", "{C.yaml}", "{s.h5}", "-o", "{out}"), ("C.yaml", "C.h5", "s.h5")),
    "report": (("report", "{C.h5}", "-o", "{out}"), ("C.h5", "C.yaml")),
}


def _spell(inp: str, how: str) -> str:
    return {"same": inp, "dot": f"./{inp}", "dotdot": f"../work/{inp}", "folder": "."}[how]


def test_campaign_no_spelling_of_an_input_as_the_output_changes_a_byte(lab, tmp_path):
    """Every writing command x every input x {same path, ./, ../, the folder holding it} x {--force or not}."""
    from cliutil import run  # in-process: 100+ runs

    cases = refusals = 0
    for cmd, (template, inputs) in COMMANDS.items():
        for inp in inputs:
            for how in ("same", "dot", "dotdot", "folder"):
                for force in (False, True):
                    d = tmp_path / f"{cmd}-{inp}-{how}-{force}" / "work"
                    shutil.copytree(lab, d)
                    before = {p.name: digest(p) for p in d.iterdir() if p.is_file()}
                    args = [_spell(inp, how) if a == "{out}" else a.strip("{}") for a in template]
                    with contextlib.chdir(d):
                        result = run(*args, *(["--force"] if force else []), "-q")
                    cases += 1
                    assert "Traceback" not in result.output, (args, result.output)
                    assert result.exit_code in (0, 2), (args, result.exit_code, result.output)
                    refusals += result.exit_code == 2
                    after = {p.name: digest(d / p) for p in map(Path, before)}
                    assert after == before, (cmd, inp, how, force, result.output)
                    if how == "folder" and cmd != "report":
                        # -o . means "the default name in this folder": written unless it exists
                        assert result.exit_code == 0 or "exists" in result.output, (args, result.output)
    print(f"\ncampaign: {cases} cases, {refusals} refused, every input byte-identical")
    assert cases == 2 * 4 * sum(len(i) for _, i in COMMANDS.values())


# ------------------------------------------------------------------------------ no false alarms

def test_no_false_alarms_on_correct_sessions(tmp_path):
    """Correct sessions of both bundled arms, random errors, one to three placements, several seeds:
    every calibration passes every plausibility check (the count goes into the issue note)."""
    from ccmma_cli.calibration import calibrate
    from ccmma_cli.settings import load_optimizer
    from ccmma_cli.simulate import NoiseModel, Placement, error_table, simulate_session

    plans = {"ccmma-4dof": (["700,-450,0,90"], ["700,-450,0,90", "650,-300,150,60,15"],
                            ["700,-450,0,90", "600,-350,-100,45", "650,-300,150,60,15"]),
             "compact-4dof": (["500,-400,0,90"], ["500,-400,0,90", "550,-400,-100,90,20"])}
    count = 0
    failures = []
    cfg = load_optimizer(None)
    for arm_name, placements in plans.items():
        arm = load_arm(arm_name)
        for k, places in enumerate(placements):
            for seed in (11, 12, 13):
                rng = np.random.default_rng(seed)
                table = error_table("random", arm, rng)
                try:
                    session, _ = simulate_session(arm, table, [Placement.parse(p) for p in places], n_holes=10,
                                                  pitch_mm=100.0, poses_per_hole=12, noise=NoiseModel(), seed=seed)
                except Exception as exc:  # noqa: BLE001 - an unreachable plan is not a calibration
                    pytest.fail(f"{arm_name} {places}: {exc}")
                cal = calibrate(arm, session, cfg, seed=seed)
                count += 1
                failures += [(arm_name, k, seed, c.name, c.value) for c in cal.checks if not c.passed]
    print(f"\nno-false-alarm sweep: {count} calibrations, {len(failures)} failed checks")
    assert not failures
    assert count == 3 * (len(plans["ccmma-4dof"]) + len(plans["compact-4dof"]))
