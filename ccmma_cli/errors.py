"""One exception family. Every message names the file, the field, what was expected and the fix."""

from __future__ import annotations


class CcmmaError(Exception):
    """Base of every error ccmma reports to a user (the CLI turns it into exit code 2)."""

    exit_code = 2

    def __init__(self, message: str, *, path: object = None, field: str | None = None,
                 fix: str | None = None):
        self.path = None if path is None else str(path)
        self.field = field
        self.fix = fix
        self.detail = message
        super().__init__(self._compose())

    def _compose(self) -> str:
        parts = []
        if self.path:
            parts.append(f"{self.path}:")
        if self.field:
            parts.append(f"field '{self.field}':")
        parts.append(self.detail)
        text = _sentence(" ".join(parts))
        if self.fix:
            # its own sentence: capitalised ("... even with --force. choose another name." before)
            text += " " + _sentence(self.fix[:1].upper() + self.fix[1:])
        return text


def _sentence(text: str) -> str:
    """`text` ending in one full stop; an ellipsis ("0, 1, 2, ...") or a question is kept as it is
    (stripping the dots and adding one gave "0, 1, 2, .")."""
    if text.endswith(("...", "?", "!")):
        return text
    return text.rstrip(".") + "."


class ConfigError(CcmmaError):
    """An arm or optimizer config is missing, malformed or inconsistent."""


class SessionError(CcmmaError):
    """A session file (or a CSV log) cannot be used as calibration data."""


class CalibrationError(CcmmaError):
    """A calibration cannot be carried out or its result file is unusable."""


class SimulationError(CcmmaError):
    """A simulated session cannot be generated (unreachable hole, bad option)."""


class OutputError(CcmmaError):
    """An output cannot be written (exists without --force, folder not writable)."""
