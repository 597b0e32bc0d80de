"""Optimizer settings (`ccmma-optimizer` v1, configs/gsaa.yaml): bounds, GSAA, polish, tolerance.

Read strictly: unknown keys are errors. A file may give any subset of the keys; the rest take
the defaults below, which are the values in configs/gsaa.yaml.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field

import numpy as np

from ccmma_cli.arm import FIELDS, finite_float, load_yaml, resolve_config, short_repr
from ccmma_cli.errors import ConfigError
from ccmma_cli.gsaa import GsaaSettings

OPTIMIZER_FORMAT = "ccmma-optimizer"
OPTIMIZER_FORMAT_VERSION = 1


@dataclass(frozen=True)
class Bounds:
    """Half widths of the search box around zero error, per field."""

    l_mm: float = 1.0
    d_mm: float = 1.0
    alpha_rad: float = 0.01
    beta_rad: float = 0.01
    theta_rad: float = 0.01

    def half_widths(self, n_joints: int) -> np.ndarray:
        per = np.array([getattr(self, f"{f}_{'mm' if f in ('l', 'd') else 'rad'}") for f in FIELDS])
        return np.tile(per, n_joints)


@dataclass(frozen=True)
class PolishSettings:
    enabled: bool = True
    max_nfev: int = 200
    ftol: float = 1e-12


@dataclass(frozen=True)
class RejectionSettings:
    """After a first fit, a sample whose position error exceeds k_sigma robust sigmas of its hole
    (sigma = median |e| / 1.5382, the median of a 3-D normal's norm) is excluded and the fit
    repeated, at most max_rounds times and max_fraction of the samples; a hole keeps >= 3."""

    enabled: bool = True
    k_sigma: float = 6.0
    max_fraction: float = 0.05
    max_rounds: int = 3


@dataclass(frozen=True)
class OptimizerConfig:
    bounds: Bounds = field(default_factory=Bounds)
    gsaa: GsaaSettings = field(default_factory=GsaaSettings)
    polish: PolishSettings = field(default_factory=PolishSettings)
    rejection: RejectionSettings = field(default_factory=RejectionSettings)
    tolerance: float = 0.01
    source: str = "<defaults>"

    def to_dict(self) -> dict:
        return {"format": OPTIMIZER_FORMAT, "format_version": OPTIMIZER_FORMAT_VERSION,
                "bounds": dataclasses.asdict(self.bounds), "gsaa": dataclasses.asdict(self.gsaa),
                "polish": dataclasses.asdict(self.polish), "rejection": dataclasses.asdict(self.rejection),
                "identifiability": {"tolerance": self.tolerance}}


MAX_COUNT = 10**7  # population, generations, rounds...: far beyond any use, small enough to allocate


def _section(cls, doc, path, name):
    if doc is None:
        return cls()
    if not isinstance(doc, dict):
        raise ConfigError("expected a mapping", path=path, field=name)
    known = {f.name: f for f in dataclasses.fields(cls)}
    values = {}
    for key, value in doc.items():
        if key not in known:
            raise ConfigError(f"unknown key; allowed: {sorted(known)}", path=path, field=f"{name}.{key}",
                              fix="remove or rename it")
        default = getattr(cls(), key)
        where = f"{name}.{key}"
        if isinstance(default, bool):
            if not isinstance(value, bool):
                raise ConfigError(f"expected true or false, found {value!r}", path=path, field=where)
        elif isinstance(default, int):
            if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= MAX_COUNT:
                raise ConfigError(f"expected a whole number from 1 to {MAX_COUNT}, found {short_repr(value)}",
                                  path=path, field=where)
        else:
            if finite_float(value) is None:
                raise ConfigError(f"expected a finite number, found {short_repr(value)}", path=path, field=where)
            value = float(value)
            if value < 0:
                raise ConfigError(f"expected a number >= 0, found {value}", path=path, field=where)
        values[key] = value
    return cls(**values)


def optimizer_from_dict(doc, source: str = "<dict>") -> OptimizerConfig:
    path = source
    if not isinstance(doc, dict):
        raise ConfigError("expected a YAML mapping at the top level", path=path,
                          fix="start the file with 'format: ccmma-optimizer'")
    allowed = {"format", "format_version", "bounds", "gsaa", "polish", "rejection", "identifiability"}
    unknown = sorted(set(map(str, doc)) - allowed)
    if unknown:
        raise ConfigError(f"unknown key; allowed: {sorted(allowed)}", path=path, field=unknown[0],
                          fix="remove or rename it")
    if doc.get("format") != OPTIMIZER_FORMAT:
        raise ConfigError(f"expected format '{OPTIMIZER_FORMAT}', found {doc.get('format')!r}",
                          path=path, field="format", fix="is this an optimizer config (like configs/gsaa.yaml)?")
    if doc.get("format_version") != OPTIMIZER_FORMAT_VERSION:
        raise ConfigError(f"expected format_version 1, found {doc.get('format_version')!r}", path=path,
                          field="format_version")
    bounds = _section(Bounds, doc.get("bounds"), path, "bounds")
    for f in dataclasses.fields(Bounds):
        if getattr(bounds, f.name) <= 0:
            raise ConfigError("a half width must be > 0", path=path, field=f"bounds.{f.name}")
    gsaa = _section(GsaaSettings, doc.get("gsaa"), path, "gsaa")
    if not 0 < gsaa.cooling < 1:
        raise ConfigError(f"expected 0 < cooling < 1, found {gsaa.cooling}", path=path, field="gsaa.cooling")
    if gsaa.population < 4:
        raise ConfigError("expected a population of at least 4", path=path, field="gsaa.population")
    for key in ("crossover_floor", "mutation_floor"):
        if not 0 <= getattr(gsaa, key) <= 1:
            raise ConfigError("expected a probability in [0, 1]", path=path, field=f"gsaa.{key}")
    if gsaa.population_growth < 1:
        raise ConfigError(f"expected population_growth >= 1, found {gsaa.population_growth}", path=path,
                          field="gsaa.population_growth", fix="use 2 (IPOP's doubling) or 1 (no growth)")
    if not 0 < gsaa.initial_step <= 1:
        raise ConfigError(f"expected 0 < initial_step <= 1 (a fraction of the box), found {gsaa.initial_step}",
                          path=path, field="gsaa.initial_step")
    polish = _section(PolishSettings, doc.get("polish"), path, "polish")
    rejection = _section(RejectionSettings, doc.get("rejection"), path, "rejection")
    if not 0 <= rejection.max_fraction < 0.5:
        raise ConfigError("expected a fraction in [0, 0.5)", path=path, field="rejection.max_fraction")
    if rejection.k_sigma < 2:
        raise ConfigError("expected k_sigma >= 2 (smaller rejects ordinary noise)", path=path,
                          field="rejection.k_sigma")
    ident = doc.get("identifiability") or {}
    if not isinstance(ident, dict) or set(ident) - {"tolerance"}:
        raise ConfigError("expected a mapping with the key 'tolerance'", path=path, field="identifiability")
    tol = ident.get("tolerance", 0.01)
    if finite_float(tol) is None or not 0 < tol < 1:
        raise ConfigError(f"expected a number in (0, 1), found {short_repr(tol)}", path=path,
                          field="identifiability.tolerance")
    return OptimizerConfig(bounds=bounds, gsaa=gsaa, polish=polish, rejection=rejection, tolerance=float(tol),
                           source=source)


def load_optimizer(name_or_path: str | os.PathLike | None) -> OptimizerConfig:
    """Read an optimizer config by path or name in configs/ (None: configs/gsaa.yaml, or the
    built-in defaults when that file cannot be found)."""
    if name_or_path is None:
        try:
            path = resolve_config("gsaa", "optimizer")
        except ConfigError:
            return OptimizerConfig()
    else:
        path = resolve_config(name_or_path, "optimizer")
    return optimizer_from_dict(load_yaml(path), source=str(path))
