"""The reference sphere (docs/METROLOGY.md, "Acceptance tests"): simulated sphere sessions and the
least-squares sphere fit.

A simulated operator touches the sphere with the ball tip at K points spread over its upper
hemisphere (a Fibonacci spiral over the cap, turned by a random angle per sphere), each from an
articulation found by the generic inverse kinematics of the TRUE arm (random starts: the
redundant arm reaches a point in many ways). The tip centre then lies on the sphere of radius
R + r_tip along the surface normal; the contact error is added along that normal, the encoder
noise to the readings. Everything random comes from one generator seeded by `seed`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from datetime import UTC, datetime

import numpy as np
from scipy.optimize import least_squares

from ccmma_cli.arm import ArmModel
from ccmma_cli.errors import SimulationError
from ccmma_cli.session import MAX_SPHERE_DIAMETER_MM, MIN_SAMPLES_PER_SPHERE, Session, Truth
from ccmma_cli.simulate import GENERATOR, GENERATOR_VERSION, TIME_STEP_S, NoiseModel, solve_ik

MAX_POLAR_DEG = 80.0    # the lowest probing: 10 deg above the equator (the stem holds the sphere below)


def parse_center(text: str) -> np.ndarray:
    """"X,Y,Z" in mm (the CLI's --sphere-center)."""
    fix = "write X,Y,Z in mm in the arm's base frame, e.g. --sphere-center 800,0,0"
    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) != 3:
        raise SimulationError(f"expected 3 comma-separated numbers, found {len(parts)} in {text!r}",
                              field="--sphere-center", fix=fix)
    try:
        v = np.array([float(p) for p in parts])
    except ValueError:
        raise SimulationError(f"expected numbers, found {text!r}", field="--sphere-center", fix=fix) from None
    if not np.all(np.isfinite(v)):
        raise SimulationError(f"expected finite numbers, found {text!r}", field="--sphere-center", fix=fix)
    return v


def hemisphere_directions(k: int, turn_rad: float = 0.0) -> np.ndarray:
    """K unit vectors spread evenly (equal area, Fibonacci spiral) over the cap from the pole down
    to MAX_POLAR_DEG, the first at the pole, turned by `turn_rad` about z."""
    i = np.arange(k, dtype=np.float64)
    zmin = math.cos(math.radians(MAX_POLAR_DEG))
    z = 1.0 - (1.0 - zmin) * i / max(k - 1, 1)
    phi = turn_rad + i * math.pi * (3.0 - math.sqrt(5.0))
    rho = np.sqrt(np.clip(1.0 - z * z, 0.0, None))
    return np.stack([rho * np.cos(phi), rho * np.sin(phi), z], axis=1)


def simulate_sphere_session(arm: ArmModel, true_errors, centers_mm, *, diameter_mm: float, points_per_sphere: int = 25,
                            u95_mm: float = 0.0, noise: NoiseModel = NoiseModel(), seed: int = 0,
                            angle_unit: str = "rad") -> tuple[Session, Truth]:
    """A sphere session of `arm` whose true errors are `true_errors` (J, 5); the ball tip of
    diameter arm.tip_diameter_mm. `noise.seating_mm` is the contact error along the normal."""
    e = np.asarray(true_errors, dtype=np.float64)
    if e.shape != (arm.n_joints, 5) or not np.all(np.isfinite(e)):
        raise SimulationError(f"expected a finite ({arm.n_joints}, 5) error table, found shape {e.shape}",
                              field="--errors")
    centers = np.asarray(centers_mm, dtype=np.float64).reshape(-1, 3)
    if centers.shape[0] < 1:
        raise SimulationError("expected at least one sphere centre", field="--sphere-center",
                              fix="give --sphere-center X,Y,Z once per sphere (or position of it)")
    if not (isinstance(diameter_mm, int | float) and math.isfinite(diameter_mm)
            and 0 < diameter_mm <= MAX_SPHERE_DIAMETER_MM):
        raise SimulationError(f"expected a diameter in (0, {MAX_SPHERE_DIAMETER_MM:g}] mm, found {diameter_mm!r}",
                              field="--sphere-diameter-mm", fix="give the reference sphere's diameter in mm")
    if isinstance(points_per_sphere, bool) or not isinstance(points_per_sphere, int | np.integer) \
            or points_per_sphere < MIN_SAMPLES_PER_SPHERE:
        raise SimulationError(f"expected a whole number >= {MIN_SAMPLES_PER_SPHERE}, found {points_per_sphere!r}",
                              field="--points-per-sphere", fix="ISO 10360-12 probes 25 points")
    if angle_unit not in ("rad", "deg"):
        raise SimulationError(f"expected 'rad' or 'deg', found {angle_unit!r}", field="--angle-unit")
    k = int(points_per_sphere)
    rng = np.random.default_rng(seed)
    radius = diameter_mm / 2 + arm.tip_diameter_mm / 2           # of the tip centres
    dirs = np.concatenate([hemisphere_directions(k, rng.uniform(0, 2 * math.pi)) for _ in centers])
    index = np.repeat(np.arange(centers.shape[0]), k).astype(np.int64)
    contact = rng.normal(scale=noise.seating_mm, size=index.size)
    targets = centers[index] + (radius + contact)[:, None] * dirs
    sigma = np.where(arm.revolute, noise.revolute_rad, noise.prismatic_mm)
    margin = np.minimum(6.0 * sigma, 0.05 * (arm.ranges[:, 1] - arm.ranges[:, 0]))
    q = np.full((index.size, arm.n_joints), np.nan)
    todo = np.arange(index.size)
    for n_starts in (3, 12, 48):
        sol, ok = solve_ik(arm, e, targets[todo], rng, n_starts=n_starts, margin=margin)
        q[todo[ok]] = sol[ok]
        todo = todo[~ok]
        if todo.size == 0:
            break
    if todo.size:
        r = int(todo[0])
        c = centers[index[r]]
        raise SimulationError(f"probing {r} of the sphere at ({c[0]:.1f}, {c[1]:.1f}, {c[2]:.1f}) mm cannot be "
                              "reached within the joint ranges", field="--sphere-center",
                              fix="move the sphere inside the arm's reach (ccmma plan shows the reach)")
    readings = np.clip(q + rng.normal(size=q.shape) * sigma, arm.ranges[:, 0], arm.ranges[:, 1])
    n = index.size
    session = Session(arm_name=arm.name, readings=readings, hole=np.zeros(n, np.int64),
                      placement=np.zeros(n, np.int64), pitch_mm=0.0, n_holes=0, board_positions_mm=np.zeros((0, 3)),
                      units=tuple(angle_unit if rev else "mm" for rev in arm.revolute),
                      created=datetime.now(UTC).isoformat(timespec="seconds"),
                      time_s=np.arange(n, dtype=np.float64) * TIME_STEP_S, meta={"notes": "simulated by ccmma"},
                      has_truth=True, artefact="sphere", sphere_diameter_mm=float(diameter_mm),
                      sphere_u95_mm=float(u95_mm), sphere_index=index)
    truth = Truth(errors=e.copy(), attrs={
        "generator": GENERATOR, "generator_version": GENERATOR_VERSION, "seed": int(seed), "artefact": "sphere",
        "sphere_centers_mm": centers.ravel().tolist(), "tip_diameter_mm": float(arm.tip_diameter_mm),
        "tool_mm": [float(v) for v in arm.tool_mm],
        "revolute_noise_rad": float(noise.revolute_rad), "prismatic_noise_mm": float(noise.prismatic_mm),
        "contact_noise_mm": float(noise.seating_mm), "points_per_sphere": k})
    return session, truth


# --------------------------------------------------------------------------------------------
# The fit


@dataclass(frozen=True)
class SphereFit:
    """A least-squares sphere through points (mm) and its standard uncertainties (from the
    residual scatter: s^2 (J^T J)^-1, s^2 = sum r^2 / (n - 4))."""

    center_mm: np.ndarray
    radius_mm: float
    u_center_mm: np.ndarray
    u_radius_mm: float
    radial_mm: np.ndarray        # |p_i - c| per point
    n_points: int
    algebraic_radius_mm: float

    @property
    def form_mm(self) -> float:
        return float(self.radial_mm.max() - self.radial_mm.min())


def algebraic_sphere(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Linear least squares of |p|^2 = 2 c.p + (R^2 - |c|^2): the starting point."""
    p = np.asarray(points, dtype=np.float64)
    a = np.column_stack([2.0 * p, np.ones(p.shape[0])])
    sol, *_ = np.linalg.lstsq(a, np.sum(p * p, axis=1), rcond=None)
    c = sol[:3]
    return c, float(math.sqrt(max(sol[3] + c @ c, 0.0)))


def fit_sphere(points) -> SphereFit:
    """Algebraic start, then the geometric fit (minimise sum (|p_i - c| - R)^2, scipy LM,
    tolerances at machine precision so that the optimum, not the stopping rule, is reported)."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < MIN_SAMPLES_PER_SPHERE or not np.all(np.isfinite(p)):
        raise SimulationError(f"expected at least {MIN_SAMPLES_PER_SPHERE} finite points (n, 3), found "
                              f"shape {p.shape}", field="points")
    c0, r0 = algebraic_sphere(p)

    def fun(x):
        return np.linalg.norm(p - x[:3], axis=1) - x[3]

    def jac(x):
        d = p - x[:3]
        dist = np.linalg.norm(d, axis=1)
        return np.column_stack([-d / dist[:, None], -np.ones(p.shape[0])])

    res = least_squares(fun, np.append(c0, r0), jac=jac, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15,
                        max_nfev=1000)
    x = res.x
    r = fun(x)
    jm = jac(x)
    dof = p.shape[0] - 4
    s2 = float(r @ r) / dof if dof > 0 else float("nan")
    try:
        cov = s2 * np.linalg.inv(jm.T @ jm)
        u = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    except np.linalg.LinAlgError:
        u = np.full(4, np.inf)
    return SphereFit(center_mm=x[:3].copy(), radius_mm=float(x[3]), u_center_mm=u[:3], u_radius_mm=float(u[3]),
                     radial_mm=np.linalg.norm(p - x[:3], axis=1), n_points=int(p.shape[0]), algebraic_radius_mm=r0)
