"""Shared helpers for tests that drive the CLI in-process."""

from __future__ import annotations

import shutil
from pathlib import Path

from typer.testing import CliRunner

from ccmma_cli.cli import app

runner = CliRunner()


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


def assert_refused(result, *fragments):
    """Exit code 2, every fragment in the (whitespace-folded) output, no traceback."""
    assert result.exit_code == 2, result.output
    text = " ".join(result.output.split())
    for frag in fragments:
        assert frag in text, (frag, text)
    assert "Traceback" not in result.output


def copy_folder(src: Path, tmp_path: Path) -> Path:
    """A fresh copy of a module's prepared folder for one test: no test sees another's outputs."""
    d = tmp_path / "work"
    shutil.copytree(src, d)
    return d
