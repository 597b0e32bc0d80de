"""An arm's specification (`ccmma-spec` v1): maximum permissible errors of the ISO 10360-12-style
acceptance tests, the test uncertainty of each, and the ISO 14253-1 guarded decision rule.

All values are micrometres (the keys say so); lengths L in the length MPE are mm."""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

from ccmma_cli.arm import load_yaml, short_repr
from ccmma_cli.errors import ConfigError

SPEC_FORMAT = "ccmma-spec"
SPEC_FORMAT_VERSION = 1
TESTS = ("length", "ldia", "psize", "pform")
CONFORMS, NOT_CONFORMS, UNDECIDED = "conforms", "does-not-conform", "undecided"
DECISIONS = (CONFORMS, NOT_CONFORMS, UNDECIDED)

_TOP = {"format", "format_version", "mpe", "test_uncertainty_um", "description"}
_MPE = {"length_um", "ldia_um", "psize_um", "pform_um"}
_LENGTH = {"A", "L_per_um", "max"}
_FIX = "see FORMATS.md, 'Acceptance specification (ccmma-spec v1)'"


@dataclass(frozen=True)
class Spec:
    """MPEs and test uncertainties (U, k = 2), micrometres."""

    length_a_um: float
    length_l_per_um: float          # mm of length per µm of MPE (MPE_E = A + L / L_per_um)
    length_max_um: float | None     # the cap of MPE_E (None: no cap)
    ldia_um: float
    psize_um: float
    pform_um: float
    u_length_um: float
    u_ldia_um: float
    u_psize_um: float
    u_pform_um: float
    source: str = ""

    def mpe_length_um(self, length_mm: float) -> float:
        """MPE_E(L) = min(A + L / L_per_um, max), L in mm."""
        v = self.length_a_um + abs(float(length_mm)) / self.length_l_per_um
        return v if self.length_max_um is None else min(v, self.length_max_um)


def decide(value_um: float, u_um: float, mpe_um: float) -> str:
    """ISO 14253-1 guarded acceptance: conforms when |value| + U <= MPE, does not conform when
    |value| - U > MPE, undecided otherwise (a NaN value is undecided)."""
    v = abs(float(value_um))
    if not math.isfinite(v):
        return UNDECIDED
    if v + u_um <= mpe_um:
        return CONFORMS
    if v - u_um > mpe_um:
        return NOT_CONFORMS
    return UNDECIDED


def overall(decisions) -> str:
    """does-not-conform if any is, else undecided if any is (or there is none), else conforms."""
    decisions = list(decisions)
    if NOT_CONFORMS in decisions:
        return NOT_CONFORMS
    if UNDECIDED in decisions or not decisions:
        return UNDECIDED
    return CONFORMS


def _value(value, path, field, *, positive: bool) -> float:
    if isinstance(value, str):
        raise ConfigError(f"expected a plain number in micrometres, found the string {short_repr(value)}",
                          path=path, field=field,
                          fix="write the number alone: the unit is fixed by the key (um = micrometres); "
                              "convert mm to um (x 1000)")
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ConfigError(f"expected a finite number, found {short_repr(value)}", path=path, field=field,
                          fix=_FIX)
    if value < 0 or (positive and value == 0):
        raise ConfigError(f"expected a number {'> 0' if positive else '>= 0'}, found {value!r}"
                          + (" (negative)" if value < 0 else ""), path=path, field=field,
                          fix="MPEs are positive limits and uncertainties are >= 0; give magnitudes")
    return float(value)


def _keys(doc, allowed: set, path, where: str) -> None:
    unknown = sorted(set(map(str, doc)) - allowed)
    if not unknown:
        return
    key = unknown[0]
    name = f"{where}.{key}" if where else key
    stem = key.rsplit("_", 1)[0] if "_" in key else key
    unit_hint = ""
    if key.endswith(("_mm", "_m", "_nm", "_in")) and (f"{stem}_um" in allowed or stem in allowed):
        unit_hint = f"; this format takes micrometres: rename it to '{stem}_um' (or '{stem}') and convert"
    raise ConfigError(f"unknown key {key!r}{unit_hint}; allowed: {sorted(allowed)}", path=path, field=name,
                      fix="remove or rename the key (" + _FIX + ")")


def _mapping(doc, path, field) -> dict:
    if not isinstance(doc, dict):
        raise ConfigError(f"expected a mapping, found {short_repr(doc)}", path=path, field=field, fix=_FIX)
    return doc


def spec_from_dict(doc, source: str = "<spec>") -> Spec:
    """Validate a parsed `ccmma-spec` v1 mapping (strict: unknown keys, strings with units, negative
    values and a missing MPE or test uncertainty are refused)."""
    path = source
    doc = _mapping(doc, path, "/")
    _keys(doc, _TOP, path, "")
    if doc.get("format") != SPEC_FORMAT:
        raise ConfigError(f"expected format '{SPEC_FORMAT}', found {doc.get('format')!r}", path=path,
                          field="format", fix="is this an acceptance specification? " + _FIX[:1].upper() + _FIX[1:])
    if doc.get("format_version") != SPEC_FORMAT_VERSION or isinstance(doc.get("format_version"), bool):
        raise ConfigError(f"expected format_version {SPEC_FORMAT_VERSION}, found {doc.get('format_version')!r}",
                          path=path, field="format_version", fix="this ccmma reads ccmma-spec version 1")
    if "description" in doc and not isinstance(doc["description"], str):
        raise ConfigError("expected a string", path=path, field="description")
    if "mpe" not in doc:
        raise ConfigError("missing the maximum permissible errors", path=path, field="mpe",
                          fix="add 'mpe:' with length_um, ldia_um, psize_um and pform_um (" + _FIX + ")")
    mpe = _mapping(doc["mpe"], path, "mpe")
    _keys(mpe, _MPE, path, "mpe")
    for key in sorted(_MPE):
        if key not in mpe:
            raise ConfigError("missing MPE", path=path, field=f"mpe.{key}",
                              fix="every test needs its maximum permissible error from the arm's data sheet")
    length = mpe["length_um"]
    if not isinstance(length, dict):
        raise ConfigError(f"expected a mapping {{A, L_per_um, max}}, found {short_repr(length)}", path=path,
                          field="mpe.length_um", fix="MPE_E(L) = min(A + L/L_per_um, max), L in mm: "
                          "write e.g. {A: 20.0, L_per_um: 50.0, max: 60.0}")
    _keys(length, _LENGTH, path, "mpe.length_um")
    for key in ("A", "L_per_um"):
        if key not in length:
            raise ConfigError("missing MPE term", path=path, field=f"mpe.length_um.{key}",
                              fix="MPE_E(L) = min(A + L/L_per_um, max): give A (um) and L_per_um (mm per um)")
    a = _value(length["A"], path, "mpe.length_um.A", positive=True)
    lper = _value(length["L_per_um"], path, "mpe.length_um.L_per_um", positive=True)
    cap = None
    if length.get("max") is not None:
        cap = _value(length["max"], path, "mpe.length_um.max", positive=True)
        if cap < a:
            raise ConfigError(f"expected max >= A ({a:g} um), found {cap:g}", path=path,
                              field="mpe.length_um.max", fix="the cap cannot be below the constant term")
    if "test_uncertainty_um" not in doc:
        raise ConfigError("missing the test uncertainties", path=path, field="test_uncertainty_um",
                          fix="add 'test_uncertainty_um: {length: U, ldia: U, psize: U, pform: U}' (U at k = 2, "
                              "in um; 0 for a decision without guard band)")
    unc = _mapping(doc["test_uncertainty_um"], path, "test_uncertainty_um")
    _keys(unc, set(TESTS), path, "test_uncertainty_um")
    for key in TESTS:
        if key not in unc:
            raise ConfigError("missing test uncertainty", path=path, field=f"test_uncertainty_um.{key}",
                              fix="give U (k = 2) in um for every test; 0 means no guard band")
    return Spec(length_a_um=a, length_l_per_um=lper, length_max_um=cap,
                ldia_um=_value(mpe["ldia_um"], path, "mpe.ldia_um", positive=True),
                psize_um=_value(mpe["psize_um"], path, "mpe.psize_um", positive=True),
                pform_um=_value(mpe["pform_um"], path, "mpe.pform_um", positive=True),
                u_length_um=_value(unc["length"], path, "test_uncertainty_um.length", positive=False),
                u_ldia_um=_value(unc["ldia"], path, "test_uncertainty_um.ldia", positive=False),
                u_psize_um=_value(unc["psize"], path, "test_uncertainty_um.psize", positive=False),
                u_pform_um=_value(unc["pform"], path, "test_uncertainty_um.pform", positive=False),
                source=str(source))


def load_spec(path: str | os.PathLike) -> Spec:
    """Read a `ccmma-spec` v1 YAML file (strict YAML: duplicate keys refused)."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError("the specification file does not exist" if not p.exists() else
                          "expected a file, found a directory", path=path,
                          fix="give the path of a ccmma-spec YAML file (e.g. configs/spec-example.yaml)")
    return spec_from_dict(load_yaml(p, ConfigError), source=str(path))
