"""CSV angle logs: one row per sample, a header naming the columns.

Columns: `hole` (0-based hole index; optional only where a caller says so), optional
`placement` (0-based board placement) and `time` (seconds), and one column per joint named as
in the arm config (e.g. z1, q2, q3, q4). Prismatic columns are mm; revolute columns are in the
angle unit the caller names (rad or deg). Every cell must hold a finite number; anything else is
refused with a message that names the file, the data row (1-based), the line and the column.
"""

from __future__ import annotations

import csv
import dataclasses
import difflib
import io
import math
import os
import re
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from ccmma_cli.arm import ArmModel, short_repr
from ccmma_cli.errors import SessionError
from ccmma_cli.session import (
    ANGLE_UNITS,
    MAX_HOLES,
    MAX_INDEX,
    MAX_PITCH_MM,
    MAX_SPHERE_DIAMETER_MM,
    MIN_SAMPLES_PER_SPHERE,
    Session,
    check_board_cte,
    check_samples_per_hole,
    check_temperatures,
    existing_file,
)

INDEX_COLUMNS = ("hole", "placement", "sphere")   # sphere: sphere logs only (read_sphere_csv_log)
OPTIONAL_COLUMNS = ("placement", "time", "temperature_C", "board_temperature_C")
JOINT_TEMPERATURE_PREFIX = "t_"       # t_<joint name>: that joint's temperature, °C
DECIMALS = (".", ",")
_BAD_DELIMITERS = set('0123456789+-eE"\r\n')
_INT_RE = re.compile(r"\+?[0-9]+")
_NUMBER_RE = re.compile(r"[+-]?([0-9]+(\.[0-9]*)?|\.[0-9]+)([eE][+-]?[0-9]+)?")
_NONFINITE = {"nan", "+nan", "-nan", "inf", "+inf", "-inf", "infinity", "+infinity", "-infinity"}
_SHOWN_CHARS = 24          # a cell is quoted up to this many characters: a 5000-digit cell is not echoed whole
_SHOWN_NAME_CHARS = 64     # a column name likewise (a whole TSV header read as one cell can be long)
# Placement numbers index per-placement arrays densely: /temperature/board_C holds one value for
# every number 0..max (docs/FORMATS.md §2.2) and pooled sessions number each file's placements
# after the previous file's max + 1, so a date code 20261218 as a placement made a 162 MB session
# and 2**31 - 1 a 16 GiB allocation. A placement is one set-up of the board by hand, a campaign
# has a handful, so 10,000 is far beyond any real log, and its board_C is only 80 kB. The bound
# holds whether or not the log has a board temperature column, so that adding that optional
# column never makes a log that imported refused. (The session format stores placements as
# int32, up to MAX_INDEX, and its reader keeps that bound; this one is the importer's.)
MAX_PLACEMENT = 9_999
# a one-cell header holding one of these was read with the wrong delimiter: (delimiter, how to
# pass it, how to name it)
_DELIMITER_HINTS = (("\t", "tab", "tabs"), (";", "';'", "';'"), (",", ",", "','"), ("|", "'|'", "'|'"))


@dataclass(frozen=True, eq=False)
class CsvLog:
    """A parsed CSV log in canonical units (mm / rad). Optional columns are None when absent."""

    readings: np.ndarray            # (N, J) float64, mm / rad
    units: tuple[str, ...]          # per joint: mm, or the angle unit of the file (rad / deg)
    hole: np.ndarray | None         # (N,) int64
    placement: np.ndarray | None    # (N,) int64
    time_s: np.ndarray | None       # (N,) float64
    columns: tuple[str, ...]        # the header as read
    lines: np.ndarray               # (N,) int64: the line number of each data row (1-based)
    source: str
    temperatures: dict | None = None   # temperature column name -> (N,) °C, those present
    sphere: np.ndarray | None = None   # (N,) int64, sphere logs only

    @property
    def n_samples(self) -> int:
        return int(self.readings.shape[0])


def resolve_delimiter(delimiter: str | None, decimal: str = ".") -> str:
    """The delimiter to use: None means ',' (or ';' when the decimal mark is ','); 'tab' or a
    literal backslash-t mean a tab."""
    if delimiter is None:
        return ";" if decimal == "," else ","
    if delimiter in ("tab", "\\t"):
        return "\t"
    return delimiter


def _check_dialect(path: str, delimiter: str, decimal: str) -> None:
    if decimal not in DECIMALS:
        raise SessionError(f"expected a decimal mark '.' or ',', found {decimal!r}", path=path, field="decimal",
                           fix="Pass --decimal . or --decimal ,")
    if not isinstance(delimiter, str) or len(delimiter) != 1:
        raise SessionError(f"expected a single-character delimiter, found {delimiter!r}", path=path,
                           field="delimiter", fix="Pass e.g. --delimiter , or --delimiter ';' or --delimiter tab")
    if delimiter == decimal:
        raise SessionError(f"the delimiter and the decimal mark are both {decimal!r}, so cells cannot be told "
                           "apart", path=path, field="delimiter",
                           fix="With --decimal , use another delimiter, e.g. --delimiter ';' (the default then)")
    if delimiter in _BAD_DELIMITERS:
        raise SessionError(f"expected a delimiter that cannot occur in a number, found {delimiter!r}", path=path,
                           field="delimiter", fix="Use , ; tab, space or |")


def _shown(cell: str) -> str:
    return short_repr(cell, _SHOWN_CHARS)


def _expected_columns(arm: ArmModel, require_hole: bool) -> str:
    hole = "hole" if require_hole else "hole (optional)"
    return ", ".join([hole, "placement (optional)", "time (optional)", *arm.joint_names])


def _read_rows(path: str, delimiter: str) -> list[tuple[int, list[str]]]:
    """(line number, cells) of every non-blank line; the first is the header."""
    p = existing_file(path, "CSV log", "a CSV file", missing_fix="Check the path", itself="the CSV log itself")
    try:
        raw = p.read_bytes()
        # Excel's "Unicode text" and PowerShell's default are UTF-16: name it, rather than report
        # "undecodable bytes at offset 0" (its byte-order mark is not UTF-8)
        if raw.startswith((b"\xff\xfe", b"\xfe\xff")):
            raise SessionError(f"expected UTF-8 text, found UTF-16 (the byte-order mark {raw[:2].hex(' ').upper()} "
                               "at the start)", path=path,
                               fix="Save the log as UTF-8 (in Excel: 'CSV UTF-8'; or iconv -f UTF-16 -t UTF-8)")
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise SessionError(f"expected UTF-8 text, found undecodable bytes at offset {exc.start}", path=path,
                           fix="Export the log as UTF-8 (or plain ASCII) CSV") from exc
    except OSError as exc:
        raise SessionError(f"cannot read it ({exc.strerror or exc})", path=path,
                           fix="Check the path and permissions") from exc
    reader = csv.reader(io.StringIO(text, newline=""), delimiter=delimiter, quotechar='"', strict=True)
    rows = []
    try:
        for cells in reader:
            if not cells or (len(cells) == 1 and not cells[0].strip()):
                continue            # a blank line
            rows.append((reader.line_num, [c.strip() for c in cells]))
    except csv.Error as exc:
        raise SessionError(f"line {reader.line_num}: not valid CSV ({exc})", path=path,
                           fix="Check the quoting on that line") from exc
    return rows


def _number(cell: str, decimal: str) -> float | None:
    """The cell as a float, or None if it is not a plain decimal number in this dialect."""
    if decimal == ",":
        if "." in cell:
            return None
        cell = cell.replace(",", ".")
    if not _NUMBER_RE.fullmatch(cell):
        return None
    return float(cell)


def parse_csv_log(path: str | os.PathLike, arm: ArmModel, angle_unit: str = "rad", delimiter: str = ",",
                  decimal: str = ".", require_hole: bool = True, sphere: bool = False) -> CsvLog:
    """Parse and validate a CSV log against an arm; see the module docstring for the layout.

    Revolute columns are read in `angle_unit` and returned in rad; prismatic columns are mm.
    Raises SessionError naming the file, the row, the line and the column of the first problem."""
    source = str(path)
    if angle_unit not in ANGLE_UNITS:
        raise SessionError(f"expected an angle unit rad or deg, found {angle_unit!r}", path=source,
                           field="angle_unit", fix="Pass --angle-unit rad or --angle-unit deg")
    delimiter = resolve_delimiter(delimiter, decimal)
    _check_dialect(source, delimiter, decimal)
    rows = _read_rows(source, delimiter)
    expected = (", ".join(["sphere (optional)", "time (optional)", *arm.joint_names]) if sphere
                else _expected_columns(arm, require_hole))
    if not rows:
        raise SessionError(f"the file is empty; expected a header naming the columns ({expected}) and one row "
                           "per sample", path=source, fix="Export the log again, with its header line")

    header_line, header = rows[0]
    if header and all(_number(c, decimal) is not None for c in header):
        raise SessionError(f"line {header_line}: expected a header naming the columns ({expected}), found "
                           "numbers", path=source, fix="Add a header line naming the columns")
    temperature_columns = {JOINT_TEMPERATURE_PREFIX + j for j in arm.joint_names}
    known = (set(arm.joint_names) | {"sphere", "time"} if sphere else
             set(arm.joint_names) | {"hole", *OPTIONAL_COLUMNS} | temperature_columns)
    seen: dict[str, int] = {}
    for k, name in enumerate(header):
        if name in seen and name:    # unnamed columns (two trailing delimiters) get their own hint below
            raise SessionError(f"line {header_line}: column '{name}' appears twice (columns {seen[name] + 1} and "
                               f"{k + 1})", path=source, fix="Keep one column of each name")
        seen[name] = k
    unknown = [(k, name) for k, name in enumerate(header) if name not in known]
    if unknown:
        k, name = unknown[0]
        lower = {k.lower(): k for k in sorted(known)}
        close = ([lower[name.lower()]] if name.lower() in lower else
                 [lower[c] for c in difflib.get_close_matches(name.lower(), sorted(lower), n=1)])
        hint = f" (did you mean '{close[0]}'?)" if close else ""
        more = f" ({len(unknown) - 1} more unknown column(s))" if len(unknown) > 1 else ""
        fix = "Rename or remove the column; joint columns are named as in the arm config"
        if not name:
            # an empty name is almost always a trailing delimiter or the index pandas writes
            # unless told index=False, not a column the user meant
            what = f"column {k + 1} has no name"
            hint = " (a trailing delimiter, or an index column written by pandas)"
            fix = "Remove it: drop the trailing delimiter, or write the file with pandas' to_csv(index=False)"
        else:
            what = f"unknown column {short_repr(name, _SHOWN_NAME_CHARS)} (column {k + 1})"
        if len(header) == 1:
            # one header cell: the file is split by another delimiter than the one used to read it
            other = next((d for d in _DELIMITER_HINTS if d[0] in name and d[0] != delimiter), None)
            if other is not None:
                c, arg, called = other
                hint = (f" (the header is one cell holding {called}: the file is delimited by {called}, "
                        f"not {delimiter!r})")
                fix = f"Pass --delimiter {arg}" + (" (or --decimal , if the decimal mark is ',')" if c == ";" else "")
        raise SessionError(f"line {header_line}: {what}{hint}{more}; expected "
                           f"the columns {expected} for arm '{arm.name}'", path=source, fix=fix)
    required = (["hole"] if require_hole else []) + list(arm.joint_names)
    missing = [name for name in required if name not in seen]
    if missing:
        raise SessionError(f"line {header_line}: missing column(s) {', '.join(repr(m) for m in missing)}; expected "
                           f"the columns {expected} for arm '{arm.name}'", path=source,
                           fix="Name the columns in the header line as in the arm config")

    data = rows[1:]
    if not data:
        raise SessionError(f"line {header_line}: only a header, no data rows; expected one row per sample",
                           path=source, fix="Export the log again with its samples")

    n, width = len(data), len(header)
    values = np.empty((n, width), dtype=np.float64)
    integer = {seen[c] for c in INDEX_COLUMNS if c in seen}
    for r, (line, cells) in enumerate(data, start=1):
        if len(cells) != width:
            raise SessionError(f"row {r} (line {line}): expected {width} cells (one per header column), found "
                               f"{len(cells)}", path=source, fix="Every row must have a cell for every column")
        for k, cell in enumerate(cells):
            name = header[k]
            where = f"row {r} (line {line}), column '{name}'"
            if not cell:
                raise SessionError(f"{where}: expected a number, found an empty cell", path=source,
                                   fix="Fill in the value or drop the sample")
            if k in integer:
                if not _INT_RE.fullmatch(cell):
                    raise SessionError(f"{where}: expected a non-negative integer ({name} indices are 0-based), "
                                       f"found {_shown(cell)}", path=source,
                                       fix=f"Write {name} indices as whole numbers 0, 1, 2, ...")
                # the length first: int() of more than 4300 digits raises ValueError (Python's
                # limit on str -> int), and a number longer than MAX_INDEX's digits exceeds it anyway
                digits = cell.lstrip("+").lstrip("0") or "0"
                if len(digits) > len(str(MAX_INDEX)) or int(digits) > MAX_INDEX:
                    raise SessionError(f"{where}: expected an index <= {MAX_INDEX}, found {_shown(cell)}",
                                       path=source, fix=f"Write {name} indices as small whole numbers 0, 1, 2, ...")
                values[r - 1, k] = int(digits)
                continue
            if cell.lower() in _NONFINITE:
                raise SessionError(f"{where}: expected a finite number, found {_shown(cell)}", path=source,
                                   fix="Drop or re-measure the invalid sample")
            v = _number(cell, decimal)
            if v is None:
                hint = (" (is the decimal mark ','? pass --decimal ,)" if decimal == "." and "," in cell else
                        " (is the decimal mark '.'? pass --decimal .)" if decimal == "," and "." in cell else "")
                raise SessionError(f"{where}: expected a number with decimal mark '{decimal}', found "
                                   f"{_shown(cell)}{hint}", path=source, fix="Fix the cell or drop the sample")
            if not math.isfinite(v):
                raise SessionError(f"{where}: expected a finite number, found {_shown(cell)} (overflows float64)",
                                   path=source, fix="Drop or re-measure the invalid sample")
            values[r - 1, k] = v

    readings = np.ascontiguousarray(values[:, [seen[name] for name in arm.joint_names]])
    revolute = arm.revolute
    if angle_unit == "rad":
        for j in np.flatnonzero(revolute):
            beyond = np.abs(readings[:, j]) > 2 * np.pi
            if beyond.any():
                i = int(np.argmax(beyond))
                raise SessionError(f"row {i + 1} (line {data[i][0]}), column '{arm.joint_names[j]}': holds "
                                   f"{readings[i, j]:g} rad ({int(beyond.sum())} value(s) beyond 2*pi): these look "
                                   "like degrees read as radians", path=source,
                                   fix="Pass --angle-unit deg if the log is in degrees")
    else:
        readings[:, revolute] = np.deg2rad(readings[:, revolute])
    units = tuple(angle_unit if rev else "mm" for rev in revolute)

    def column(name, dtype):
        return None if name not in seen else np.ascontiguousarray(values[:, seen[name]].astype(dtype))

    temperatures = {name: column(name, np.float64) for name in header
                    if name in ("temperature_C", "board_temperature_C") or name.startswith(JOINT_TEMPERATURE_PREFIX)}
    return CsvLog(readings=readings, units=units, hole=column("hole", np.int64),
                  placement=column("placement", np.int64), time_s=column("time", np.float64),
                  columns=tuple(header), lines=np.array([line for line, _ in data], dtype=np.int64),
                  source=source, temperatures=temperatures or None, sphere=column("sphere", np.int64))


def read_sphere_csv_log(path: str | os.PathLike, arm: ArmModel, diameter_mm: float, u95_mm: float,
                        angle_unit: str = "rad", delimiter: str = ",", decimal: str = ".") -> Session:
    """A CSV log of sphere probings (columns: one per joint, optional `sphere` index and `time`)
    as a sphere Session (docs/METROLOGY.md, "Acceptance tests") with the certificate's diameter and U95 (mm)."""
    source = str(path)
    for name, v, low_ok in (("--sphere-diameter-mm", diameter_mm, False), ("--sphere-u95-mm", u95_mm, True)):
        if v is None or not math.isfinite(v) or v < 0 or (v == 0 and not low_ok) or v > MAX_SPHERE_DIAMETER_MM:
            raise SessionError(f"expected a number of mm {'>= 0' if low_ok else '> 0'} and <= "
                               f"{MAX_SPHERE_DIAMETER_MM:g}, found {v!r}", path=source, field=name,
                               fix="give the reference sphere's certified diameter and its U95 (k = 2) in mm")
    log = parse_csv_log(path, arm, angle_unit=angle_unit, delimiter=delimiter, decimal=decimal,
                        require_hole=False, sphere=True)
    n = log.n_samples
    index = log.sphere if log.sphere is not None else np.zeros(n, dtype=np.int64)
    ids, counts = np.unique(index, return_counts=True)
    if counts.min() < MIN_SAMPLES_PER_SPHERE:
        k = int(np.argmin(counts))
        raise SessionError(f"expected at least {MIN_SAMPLES_PER_SPHERE} probings per sphere, found {int(counts[k])} "
                           f"for sphere {int(ids[k])}", path=source, field="sphere",
                           fix="probe each sphere at least 5 times spread over its surface (ISO 10360-12 uses 25)")
    return Session(arm_name=arm.name, readings=log.readings, hole=np.zeros(n, np.int64),
                   placement=np.zeros(n, np.int64), pitch_mm=0.0, n_holes=0, board_positions_mm=np.zeros((0, 3)),
                   units=log.units, created=datetime.now(UTC).isoformat(timespec="seconds"), time_s=log.time_s,
                   meta={"notes": f"imported from {Path(source).name}"}, source=source, artefact="sphere",
                   sphere_diameter_mm=float(diameter_mm), sphere_u95_mm=float(u95_mm), sphere_index=index)


def arm_temperatures(log: CsvLog, arm: ArmModel) -> np.ndarray | None:
    """The log's arm temperatures, (N,) or (N, J) °C, or None (what `measure` applies)."""
    t = {k: v for k, v in (log.temperatures or {}).items() if k != "board_temperature_C"}
    return _log_temperatures(dataclasses.replace(log, temperatures=t), arm, np.zeros(0, np.int64), None).get(
        "arm_temperature_C")


def _log_temperatures(log: CsvLog, arm: ArmModel, placement: np.ndarray, board_cte_per_K: float | None) -> dict:
    """The temperature columns as Session fields: arm_temperature_C from `temperature_C` (one sensor)
    or from one `t_<joint>` column per joint; board_temperature_C per placement from
    `board_temperature_C` (one value per placement), which needs the board's coefficient."""
    t = log.temperatures or {}
    out: dict = {}
    for name, values in t.items():
        check_temperatures(values, log.source, name)
    joint_cols = [JOINT_TEMPERATURE_PREFIX + j for j in arm.joint_names]
    given = [c for c in joint_cols if c in t]
    if given and "temperature_C" in t:
        raise SessionError("both 'temperature_C' (one sensor) and per-joint 't_<joint>' columns are given",
                           path=log.source, field=given[0], fix="Keep one of the two")
    if given and len(given) != len(joint_cols):
        missing = [c for c in joint_cols if c not in t]
        raise SessionError(f"per-joint temperatures need one column per joint; missing {', '.join(missing)}",
                           path=log.source, field=missing[0],
                           fix="Add the missing columns, or give one 'temperature_C' column")
    if given:
        out["arm_temperature_C"] = np.ascontiguousarray(np.stack([t[c] for c in joint_cols], axis=1))
    elif "temperature_C" in t:
        out["arm_temperature_C"] = t["temperature_C"]
    if "board_temperature_C" in t:
        if board_cte_per_K is None:
            raise SessionError("a board temperature column is given but not the board's expansion coefficient",
                               path=log.source, field="board_temperature_C",
                               fix="Pass --board-cte with the board's coefficient in 1/K (steel 11.5e-6)")
        bt = t["board_temperature_C"]
        board = np.full(int(placement.max()) + 1, 20.0)
        for p in np.unique(placement):
            values = bt[placement == p]
            if np.ptp(values) > 0:
                raise SessionError(f"placement {int(p)}: the board temperature changes within the placement "
                                   f"({values.min():g} to {values.max():g} °C); one value per placement is expected",
                                   path=log.source, field="board_temperature_C",
                                   fix="Give each placement's board temperature (its mean) in every row of it")
            board[int(p)] = values[0]
        out["board_temperature_C"] = board
    if board_cte_per_K is not None:
        out["board_cte_per_K"] = float(board_cte_per_K)
    return out


def _row_of(log: CsvLog, index: int) -> str:
    return f"row {index + 1} (line {int(log.lines[index])})"


def read_csv_log(path: str | os.PathLike, arm: ArmModel, angle_unit: str = "rad", delimiter: str = ",",
                 decimal: str = ".", pitch_mm: float = 100.0, n_holes: int | None = None,
                 require_hole: bool = True, board_cte_per_K: float | None = None) -> Session:
    """A CSV log as a Session (canonical mm / rad; `units` records the log's angle unit).

    The board is nominal: `n_holes` holes at `pitch_mm` (default n_holes: max hole + 1, at least
    2). With require_hole=False a log without a `hole` column is accepted and the Session's
    `hole` is None (for measuring, not for calibrating); the per-hole sample count is then not
    checked. arm_name is the arm's name, created is now, notes say where it came from."""
    source = str(path)
    if not (isinstance(pitch_mm, int | float) and math.isfinite(pitch_mm) and 0 < pitch_mm <= MAX_PITCH_MM):
        raise SessionError(f"expected a hole pitch > 0 and <= {MAX_PITCH_MM:g} mm, found {pitch_mm!r}", path=source,
                           field="pitch_mm",
                           fix="Pass --pitch-mm with the board's nominal pitch (paper: 100)")
    if board_cte_per_K is not None:
        # before the log is parsed: the session reader's own test (a coefficient in ppm/K, or NaN, was
        # written, "wrote ..." exit 0, and every reader of the session then refused it)
        check_board_cte(board_cte_per_K, source, "board_cte_per_K",
                        "Pass --board-cte in 1/K, e.g. 11.5e-6 for 11.5 ppm/K (steel)")
    log = parse_csv_log(path, arm, angle_unit=angle_unit, delimiter=delimiter, decimal=decimal,
                        require_hole=require_hole)
    n = log.n_samples
    hole = log.hole
    if hole is not None:
        top = int(hole.max())
        if n_holes is None:
            n_holes = max(top + 1, 2)
        if not 2 <= n_holes <= MAX_HOLES:
            raise SessionError(f"expected a board of 2 to {MAX_HOLES} holes, found {n_holes}", path=source,
                               field="n_holes", fix="Pass --holes with the number of holes on the board")
        if top >= n_holes:
            i = int(np.argmax(hole >= n_holes))
            raise SessionError(f"{_row_of(log, i)}, column 'hole': expected hole indices 0..{n_holes - 1} (the board "
                               f"has {n_holes} holes), found {int(hole[i])}", path=source,
                               fix="Hole indices are 0-based; check --holes and the hole column")
    elif n_holes is None:
        n_holes = 2
    placement = log.placement if log.placement is not None else np.zeros(n, dtype=np.int64)
    if int(placement.max()) > MAX_PLACEMENT:     # see MAX_PLACEMENT: they index arrays densely
        i = int(np.argmax(placement > MAX_PLACEMENT))
        raise SessionError(f"{_row_of(log, i)}, column 'placement': expected placement numbers 0 to {MAX_PLACEMENT}, "
                           f"found {int(placement[i])}; placements are numbered densely (one board temperature "
                           "is kept for every number up to the largest)", path=source,
                           fix="Number the placements 0, 1, 2, ... (one per set-up of the board), not by a date "
                               "or serial code")
    if require_hole:
        check_samples_per_hole(placement, hole, source, "hole")
    if not 2 <= int(n_holes) <= MAX_HOLES:
        raise SessionError(f"expected a board of 2 to {MAX_HOLES} holes, found {n_holes}", path=source,
                           field="n_holes", fix="Pass --holes with the number of holes on the board")
    board = np.zeros((int(n_holes), 3), dtype=np.float64)
    board[:, 0] = np.arange(int(n_holes), dtype=np.float64) * float(pitch_mm)
    return Session(arm_name=arm.name, readings=log.readings, hole=hole, placement=placement,
                   pitch_mm=float(pitch_mm), n_holes=int(n_holes), board_positions_mm=board, units=log.units,
                   created=datetime.now(UTC).isoformat(timespec="seconds"), time_s=log.time_s,
                   board_positions_certified=False, meta={"notes": f"imported from {Path(source).name}"},
                   has_truth=False, source=source, **_log_temperatures(log, arm, placement, board_cte_per_K))


def write_csv_log(path: str | os.PathLike, session: Session, arm: ArmModel, angle_unit: str = "deg",
                  delimiter: str = ",", force: bool = False) -> Path:
    """The inverse of read_csv_log: a header (hole, placement, [time], joint names) and one row
    per sample, revolute columns in `angle_unit`, floats written repr-exact. Atomic."""
    from ccmma_cli.atomic import Kind, atomic_output
    target = str(path)
    kind = Kind("CSV log with a 'hole' column", lambda p: _first_line(p).startswith("hole"))
    if angle_unit not in ANGLE_UNITS:
        raise SessionError(f"expected an angle unit rad or deg, found {angle_unit!r}", path=target,
                           field="angle_unit", fix="Use 'rad' or 'deg'")
    _check_dialect(target, delimiter, ".")
    readings = np.array(session.readings, dtype=np.float64)
    if readings.ndim != 2 or readings.shape[1] != arm.n_joints:
        raise SessionError(f"expected readings of shape (N, {arm.n_joints}) for arm '{arm.name}', found "
                           f"{readings.shape}", path=target, field="readings")
    if angle_unit == "deg":
        readings[:, arm.revolute] = np.rad2deg(readings[:, arm.revolute])
    names = ["hole", "placement"] + (["time"] if session.time_s is not None else []) + list(arm.joint_names)
    temps = {}
    if session.arm_temperature_C is not None:
        t = np.asarray(session.arm_temperature_C)
        temps = ({"temperature_C": t} if t.ndim == 1 else
                 {JOINT_TEMPERATURE_PREFIX + j: t[:, k] for k, j in enumerate(arm.joint_names)})
    if session.board_temperature_C is not None:
        temps["board_temperature_C"] = np.asarray(session.board_temperature_C)[session.placement]
    names += list(temps)
    with atomic_output(path, kind, force) as tmp:
        with open(tmp, "w", encoding="utf-8", newline="") as fh:
            w = csv.writer(fh, delimiter=delimiter, lineterminator="\n")
            w.writerow(names)
            for i in range(readings.shape[0]):
                row = [str(int(session.hole[i])), str(int(session.placement[i]))]
                if session.time_s is not None:
                    row.append(repr(float(session.time_s[i])))
                row += [repr(float(v)) for v in readings[i]]
                row += [repr(float(v[i])) for v in temps.values()]
                w.writerow(row)
    return Path(path)


def _first_line(path) -> str:
    try:
        with open(path, encoding="utf-8") as fh:
            return fh.readline(200)
    except (OSError, UnicodeDecodeError):
        return ""
