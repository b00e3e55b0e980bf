"""The Mohr-Coulomb wedge model of a cohesive step failure (SPEC.md section 4).

A corner of the step of mass M slides on a plane at angle alpha, resisted by an
internal friction ``mu`` and a macroscopic cohesion ``tau_c`` along the plane.
With ``tau_c / (rho g) = pi d B / (4 n)`` the failure condition is a quadratic in
``X = tan(alpha)``::

    0 = c X^2 - X + c + mu,      c = pi d B / (2 n H) = pi B / (2 n H_over_d)

Every function is vectorised with numpy broadcasting. Heights are given as
``H_over_d`` (the step height in grain diameters, dimensionless); angles are in
degrees; ``n`` is the number of grain diameters over which one contact's
adhesion acts (1 to 10).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import stats
from scipy.optimize import OptimizeResult, least_squares

FloatArray = NDArray[np.float64]

__all__ = [
    "ConstantFrictionFit",
    "CriticalPlaneFit",
    "NFit",
    "WeakeningFrictionFit",
    "cohesion_parameter",
    "critical_bond",
    "failure_angle",
    "failure_angle_small_bond",
    "fit_constant_friction",
    "fit_critical_plane",
    "fit_n_constant_friction",
    "fit_weakening_friction",
    "friction_angle_at_yield",
    "friction_from_angle",
    "yield_height",
]


def _positive(name: str, value: ArrayLike) -> FloatArray:
    arr = np.asarray(value, dtype=float)
    if np.any(~(arr > 0)):
        raise ValueError(f"{name} must be > 0, got {value!r}")
    return arr


def _non_negative(name: str, value: ArrayLike) -> FloatArray:
    arr = np.asarray(value, dtype=float)
    if np.any(arr < 0):
        raise ValueError(f"{name} must be >= 0, got {value!r}")
    return arr


def cohesion_parameter(bond: ArrayLike, n: ArrayLike, H_over_d: ArrayLike) -> FloatArray:
    """``c = pi d B / (2 n H) = pi B / (2 n H_over_d)`` (dimensionless)."""
    b = _non_negative("bond", bond)
    nn = _positive("n", n)
    h = _positive("H_over_d", H_over_d)
    return np.pi * b / (2.0 * nn * h)


def critical_bond(mu: ArrayLike, n: ArrayLike, H_over_d: ArrayLike) -> FloatArray:
    """Bond number above which no constant friction fits: ``B_c = n H (sqrt(mu^2+1) - mu)/(pi d)``.

    It is where the discriminant ``1 - 4 c (c + mu)`` of the quadratic vanishes.
    """
    m = np.asarray(mu, dtype=float)
    nn = _positive("n", n)
    h = _positive("H_over_d", H_over_d)
    return nn * h * (np.sqrt(m * m + 1.0) - m) / np.pi


def _tan_alpha(c: FloatArray, mu: FloatArray) -> FloatArray:
    """Finite root ``X = 2 (c + mu) / (1 + sqrt(1 - 4 c (c + mu)))``; NaN where disc < 0
    beyond rounding.

    The form is the finite root ``(1 - sqrt(disc)) / (2 c)`` multiplied through
    by its conjugate, so that ``c -> 0`` gives ``X = mu`` without 0/0.
    """
    load = 4.0 * c * (c + mu)
    disc = 1.0 - load
    root = 2.0 * (c + mu) / (1.0 + np.sqrt(np.maximum(disc, 0.0)))
    # At B = B_c the discriminant is 0 up to rounding: a few ulps below 0
    # is the double root, not "no root" (which one came out was a coin toss).
    rounding = 16.0 * np.finfo(float).eps * (1.0 + np.abs(load))
    return np.where(disc >= -rounding, root, np.nan)


def failure_angle(bond: ArrayLike, mu: ArrayLike, n: ArrayLike, H_over_d: ArrayLike) -> FloatArray:
    """Failure angle alpha (degrees) from the finite root of the wedge quadratic.

    NaN where ``B > B_c`` (no real root). ``B = 0`` gives ``atan(mu)`` exactly.
    ``mu`` may be an array (for instance one friction per Bond number).
    """
    c = cohesion_parameter(bond, n, H_over_d)
    return np.degrees(np.arctan(_tan_alpha(c, np.asarray(mu, dtype=float))))


def failure_angle_small_bond(
    bond: ArrayLike, mu: ArrayLike, n: ArrayLike, H_over_d: ArrayLike
) -> FloatArray:
    """Small-B expansion of the failure angle, ``X ~ mu + (1 + mu^2) c``, in degrees."""
    c = cohesion_parameter(bond, n, H_over_d)
    m = np.asarray(mu, dtype=float)
    return np.degrees(np.arctan(m + (1.0 + m * m) * c))


def friction_from_angle(
    alpha_deg: ArrayLike, bond: ArrayLike, n: ArrayLike, H_over_d: ArrayLike
) -> FloatArray:
    """Internal friction read from a measured angle: ``mu = tan(a) - c (1 + tan^2(a))``."""
    x = np.tan(np.radians(np.asarray(alpha_deg, dtype=float)))
    c = cohesion_parameter(bond, n, H_over_d)
    return x - c * (1.0 + x * x)


def friction_angle_at_yield(alpha_deg: ArrayLike) -> FloatArray:
    """Friction angle phi (degrees) if failure happens at the yield height: ``2 (alpha - 45)``."""
    return 2.0 * (np.asarray(alpha_deg, dtype=float) - 45.0)


def yield_height(
    tau_c_over_rho_g: ArrayLike, phi_deg: ArrayLike, alpha_deg: ArrayLike
) -> FloatArray:
    """Height (same length unit as ``tau_c/(rho g)``) at which a wedge at alpha yields.

    ``H = (2 tau_c / (rho g)) cos(phi) / (cos(alpha) sin(alpha - phi))``; minimal
    at ``alpha = 45 + phi/2`` degrees.
    """
    tau = np.asarray(tau_c_over_rho_g, dtype=float)
    phi = np.radians(np.asarray(phi_deg, dtype=float))
    alpha = np.radians(np.asarray(alpha_deg, dtype=float))
    return 2.0 * tau * np.cos(phi) / (np.cos(alpha) * np.sin(alpha - phi))


# ---------------------------------------------------------------------------
# Fits
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class ConstantFrictionFit:
    """Internal friction from the cohesionless runs: ``mu = mean(tan(alpha_i))``."""

    mu: float
    mu_stderr: float  # standard error of the mean (NaN with one run)
    n_runs: int
    bonds_used: tuple[float, ...] = (0.0,)


#: Upper bound of the fitted n. n -> infinity is alpha independent of B: a fit
#: that ends at the bound says the measured alpha does not rise with B as the
#: model needs, and its n (and B_c, and their errors) mean nothing.
N_MAX = 1e4

#: The values of n tried before the fit of n at constant mu starts its
#: optimiser from the best of them (a log grid from 0.1 to N_MAX).
N_GRID = tuple(float(x) for x in np.geomspace(0.1, N_MAX, 26))


def n_at_bound(n: float) -> bool:
    """Whether a fitted n sits at its upper bound :data:`N_MAX`."""
    return n >= 0.999 * N_MAX


@dataclass(frozen=True)
class NFit:
    """Adhesion length n fitted with a constant friction mu (held fixed)."""

    n: float
    n_stderr: float
    mu: float
    model: str  # "full" or "small_bond"
    bonds_used: tuple[float, ...]
    bonds_excluded: dict[float, str] = field(default_factory=dict)
    chi2_reduced: float = float("nan")

    @property
    def at_bound(self) -> bool:
        """n ended at :data:`N_MAX`: no rise of alpha with B to fit."""
        return n_at_bound(self.n)


@dataclass(frozen=True)
class WeakeningFrictionFit:
    """Full root fitted with ``mu = mu_0 - a B``: values and asymptotic standard errors."""

    mu0: float
    mu0_stderr: float
    a: float
    a_stderr: float
    n: float
    n_stderr: float
    bonds_used: tuple[float, ...]
    bonds_excluded: dict[float, str] = field(default_factory=dict)
    chi2_reduced: float = float("nan")
    n_fixed: bool = False

    @property
    def at_bound(self) -> bool:
        """n ended at :data:`N_MAX` (see :class:`NFit`)."""
        return n_at_bound(self.n)


def fit_constant_friction(alpha_deg: ArrayLike, bond: ArrayLike) -> ConstantFrictionFit:
    """Friction from the cohesionless runs (``bond == 0``): mean of ``tan(alpha)``.

    NaN angles (steps that did not fail) are skipped. Raises ValueError if no
    B = 0 run has a finite angle.
    """
    a = np.asarray(alpha_deg, dtype=float).ravel()
    b = np.asarray(bond, dtype=float).ravel()
    if a.shape != b.shape:
        raise ValueError(f"alpha_deg and bond must have the same length, got {a.size}, {b.size}")
    sel = (b == 0) & np.isfinite(a)
    if not np.any(sel):
        raise ValueError("bond: no run with bond == 0 and a finite alpha to fit mu from")
    mus = np.tan(np.radians(a[sel]))
    k = mus.size
    stderr = float(np.std(mus, ddof=1) / np.sqrt(k)) if k > 1 else float("nan")
    return ConstantFrictionFit(mu=float(np.mean(mus)), mu_stderr=stderr, n_runs=int(k))


@dataclass(frozen=True)
class CriticalPlaneFit:
    """Failure on the wedge's critical plane, alpha = 45 deg + phi/2, at every B > 0.

    The plane of a vertical cut that needs the most cohesion to stand (SPEC
    section 4: the yield height's minimum over alpha) lies at 45 deg + phi/2
    whatever the cohesion; steps that fail there give one alpha at every
    Bond number. ``alpha_deg`` is the per-Bond means' average weighted by
    their inverse squared standard errors, ``chi2`` (on ``dof`` = Bond numbers
    - 1) and ``p_value`` test that one alpha against those means, as if the
    means were independent.

    The runs of one deposit share its grains at every Bond number, so they
    are not: the ``trend_*`` fields test flatness over the deposits instead.
    Each deposit with angles at two or more Bond numbers gives the slope of
    its own alpha on B (least squares); ``trend_deg_per_B`` is their mean,
    ``trend_stderr`` its standard error and ``trend_p_value`` the two-sided
    t-test of a zero mean over ``trend_deposits`` deposits (NaN, and 0
    deposits, without seeds or with fewer than two such deposits).

    A slope sees a linear trend only; the ``blocks_*`` fields test one
    alpha against any dependence on B, the deposits as blocks: each run's
    angle less its deposit's mean, the statistic the sum over Bond numbers
    of n_B times the squared mean of those at B, and its null distribution
    from the Bond numbers permuted among the runs of each deposit (under
    one alpha they are exchangeable there). ``blocks_p_value`` is the share
    of ``blocks_permutations`` permutations (a fixed random stream: the same
    p for the same angles) at or above the observed statistic, counting
    the observed one; over ``blocks_deposits`` deposits with angles at two
    or more Bond numbers (NaN and 0 otherwise, as for the trend)."""

    alpha_deg: float
    alpha_stderr: float
    phi_deg: float  # 2 (alpha - 45)
    phi_stderr: float
    mu: float  # tan(phi)
    mu_stderr: float
    chi2: float
    dof: int
    p_value: float
    bonds_used: tuple[float, ...]
    n_runs: int
    trend_deg_per_B: float = math.nan
    trend_stderr: float = math.nan
    trend_p_value: float = math.nan
    trend_deposits: int = 0
    blocks_p_value: float = math.nan
    blocks_permutations: int = 0
    blocks_deposits: int = 0


#: Permutations of the Bond numbers within deposits in
#: :func:`fit_critical_plane`'s flatness test (a p-value to about 0.005).
FLATNESS_PERMUTATIONS = 9999


def fit_critical_plane(
    alpha_deg: ArrayLike, bond: ArrayLike, seed: ArrayLike | None = None
) -> CriticalPlaneFit:
    """phi and mu = tan(phi) from the failure angles of the cohesive runs,
    read as the critical plane alpha = 45 deg + phi/2 (:class:`CriticalPlaneFit`).

    One angle per run; runs at B = 0 (no cohesion, no critical height: the
    argument does not hold) and NaN angles are skipped. Each Bond number needs
    two runs (a standard error). ``seed``, each run's deposit, adds the
    trend test over the deposits. Raises ValueError without such a Bond
    number, or where the mean angle is at most 45 deg (phi <= 0)."""
    a = np.asarray(alpha_deg, dtype=float).ravel()
    b = np.asarray(bond, dtype=float).ravel()
    k = None if seed is None else np.asarray(seed).ravel()
    if a.shape != b.shape or (k is not None and k.shape != a.shape):
        sizes = ", ".join(str(x.size) for x in (a, b, k) if x is not None)
        raise ValueError(f"alpha_deg, bond and seed must have the same length, got {sizes}")
    keep = (b > 0) & np.isfinite(a) & np.isfinite(b)
    a, b = a[keep], b[keep]
    means, stderrs, bonds, n_runs = [], [], [], 0
    for bond_value in np.unique(b):
        at = a[b == bond_value]
        if at.size < 2:
            continue
        means.append(float(at.mean()))
        stderrs.append(float(at.std(ddof=1) / math.sqrt(at.size)))
        bonds.append(float(bond_value))
        n_runs += int(at.size)
    if not bonds:
        raise ValueError("bond: no Bond number > 0 with two runs and finite angles")
    m, se = np.array(means), np.array(stderrs)
    if np.any(se <= 0):
        # Identical angles at a Bond number: weigh the Bond numbers alike.
        se = np.full_like(m, 1.0)
    w = 1.0 / se**2
    alpha = float(np.sum(w * m) / np.sum(w))
    alpha_se = float(1.0 / math.sqrt(np.sum(w)))
    if alpha <= 45.0:
        raise ValueError(f"alpha_deg: mean failure angle {alpha:.2f} deg <= 45 deg, phi <= 0")
    chi2 = float(np.sum(w * (m - alpha) ** 2))
    dof = len(bonds) - 1
    phi = 2.0 * (alpha - 45.0)
    mu = math.tan(math.radians(phi))
    phi_se = 2.0 * alpha_se
    trend = {}
    if k is not None:
        trend = _trend_over_deposits(a, b, k[keep]) | _flatness_within_deposits(a, b, k[keep])
    return CriticalPlaneFit(
        alpha_deg=alpha,
        alpha_stderr=alpha_se,
        phi_deg=phi,
        phi_stderr=phi_se,
        mu=mu,
        mu_stderr=(1.0 + mu * mu) * math.radians(phi_se),
        chi2=chi2,
        dof=dof,
        p_value=float(stats.chi2.sf(chi2, dof)) if dof > 0 else math.nan,
        bonds_used=tuple(bonds),
        n_runs=n_runs,
        **trend,
    )


def _trend_over_deposits(a: FloatArray, b: FloatArray, seed: np.ndarray) -> dict[str, float]:
    """Each deposit's least-squares slope of alpha on B, and the t-test of
    their mean (:class:`CriticalPlaneFit`'s ``trend_*``)."""
    slopes = []
    for k in np.unique(seed):
        mine = seed == k
        if np.ptp(b[mine]) > 0:
            slopes.append(float(np.polyfit(b[mine], a[mine], 1)[0]))
    if len(slopes) < 2:
        return {}
    v = np.array(slopes)
    se = float(v.std(ddof=1) / math.sqrt(v.size))
    # Slopes equal to rounding (hand-made angles) have no spread to test.
    spread = se > 1e-9 * max(float(np.abs(v).max()), 1e-300)
    return {
        "trend_deg_per_B": float(v.mean()),
        "trend_stderr": se if spread else 0.0,
        "trend_p_value": float(stats.ttest_1samp(v, 0.0).pvalue) if spread else math.nan,
        "trend_deposits": int(v.size),
    }


def _flatness_within_deposits(
    a: FloatArray, b: FloatArray, seed: np.ndarray, permutations: int = FLATNESS_PERMUTATIONS
) -> dict[str, float]:
    """The permutation test of one alpha at every Bond number, the deposits
    as blocks (:class:`CriticalPlaneFit`'s ``blocks_*``)."""
    blocks = [np.flatnonzero(seed == k) for k in np.unique(seed)]
    blocks = [i for i in blocks if np.unique(b[i]).size >= 2]
    if len(blocks) < 2:
        return {}
    runs = np.concatenate(blocks)
    deposit = np.repeat(np.arange(len(blocks)), [i.size for i in blocks])
    # The deposits' own levels (their grains) out; what is left is B's.
    centred = a[runs] - np.array([a[i].mean() for i in blocks])[deposit]
    levels, label = np.unique(b[runs], return_inverse=True)
    n_at = np.bincount(label, minlength=levels.size)

    def statistic(labels: np.ndarray) -> np.ndarray:
        # labels: (rows, runs); per row, sum over B of (sum of centred at B)^2 / n_B.
        rows = labels.shape[0]
        flat = (labels + levels.size * np.arange(rows)[:, None]).ravel()
        sums = np.bincount(flat, np.tile(centred, rows), minlength=rows * levels.size)
        return np.sum(sums.reshape(rows, levels.size) ** 2 / n_at, axis=1)

    observed = statistic(label[None, :])[0]
    rng = np.random.default_rng(20261218)
    # A random order within each deposit: argsort of deposit + U(0, 1).
    exceed = 0
    for lo in range(0, permutations, 1000):
        rows = min(1000, permutations - lo)
        order = np.argsort(deposit + rng.random((rows, deposit.size)), axis=1, kind="stable")
        exceed += int(np.sum(statistic(label[order]) >= observed * (1.0 - 1e-12)))
    return {
        "blocks_p_value": (1.0 + exceed) / (1.0 + permutations),
        "blocks_permutations": permutations,
        "blocks_deposits": len(blocks),
    }


def _alpha_model_extended(bond: FloatArray, mu: FloatArray, k: float) -> FloatArray:
    """Full root with ``c = k B``, continued past B_c by the vertex ``X = 1/(2c)``.

    Used inside the optimiser only, so that parameters wandering beyond B_c
    give a finite (and penalised) residual instead of NaN.
    """
    c = k * bond
    disc = 1.0 - 4.0 * c * (c + mu)
    x = 2.0 * (c + mu) / (1.0 + np.sqrt(np.maximum(disc, 0.0)))
    return np.degrees(np.arctan(x))


def _prepare_points(
    bond: ArrayLike, alpha_deg: ArrayLike, alpha_std: ArrayLike | None
) -> tuple[FloatArray, FloatArray, FloatArray, dict[float, str]]:
    b = np.asarray(bond, dtype=float).ravel()
    a = np.asarray(alpha_deg, dtype=float).ravel()
    if a.shape != b.shape:
        raise ValueError(f"alpha_deg and bond must have the same length, got {a.size}, {b.size}")
    s = np.ones_like(a) if alpha_std is None else np.asarray(alpha_std, dtype=float).ravel()
    if s.shape != a.shape:
        raise ValueError(f"alpha_std must have the length of alpha_deg, got {s.size}")
    excluded: dict[float, str] = {}
    ok = np.isfinite(a) & np.isfinite(b)
    for bi in np.unique(b[~ok]):
        excluded[float(bi)] = "alpha is NaN (no failure measured)"
    s_ok = np.isfinite(s) & (s > 0)
    if alpha_std is not None:
        for bi in np.unique(b[ok & ~s_ok]):
            excluded.setdefault(float(bi), "alpha_std is zero or NaN")
        ok &= s_ok
    return b[ok], a[ok], s[ok], excluded


def _stderr_from_jac(jac: FloatArray, resid: FloatArray, absolute_sigma: bool) -> FloatArray:
    """Asymptotic standard errors from the Jacobian, as curve_fit reports them."""
    dof = max(resid.size - jac.shape[1], 1)
    try:
        cov = np.linalg.inv(jac.T @ jac)
    except np.linalg.LinAlgError:
        return np.full(jac.shape[1], np.nan)
    if not absolute_sigma:
        cov = cov * float(resid @ resid) / dof
    return np.sqrt(np.clip(np.diag(cov), 0.0, None))


def fit_weakening_friction(
    bond: ArrayLike,
    alpha_deg: ArrayLike,
    alpha_std: ArrayLike | None = None,
    H_over_d: float = 45.0,
    n: float | None = None,
    p0: tuple[float, float, float] | None = None,
) -> WeakeningFrictionFit:
    """Fit the full root with ``mu = mu_0 - a B`` to alpha(B) (degrees).

    # Arguments
    * ``bond``, ``alpha_deg``: one entry per run or per Bond number (e.g. ensemble means).
    * ``alpha_std``: standard deviation of each alpha (degrees); if given the fit is
      weighted by it and the errors are absolute (chi^2 not rescaled); otherwise
      unweighted with errors scaled by the residual variance (curve_fit's default).
    * ``H_over_d``: step height in grain diameters.
    * ``n``: if given, held fixed and only ``mu_0, a`` are fitted.

    # Returns
    Values, asymptotic standard errors and the Bond numbers used. Points with NaN
    alpha are excluded; so are points whose B exceeds the fitted B_c(mu(B)) (no
    real root there), after which the fit is redone. Both are listed in
    ``bonds_excluded`` with the reason.
    """
    b, a, s, excluded = _prepare_points(bond, alpha_deg, alpha_std)
    n_free = n is None
    n_par = 3 if n_free else 2
    if b.size < n_par:
        raise ValueError(f"bond: need at least {n_par} usable points, got {b.size}")
    h = float(_positive("H_over_d", H_over_d))
    if p0 is None:
        mu_guess = float(np.tan(np.radians(np.mean(a[b == b.min()]))))
        p0 = (mu_guess, 0.0, 5.0 if n is None else float(n))

    def unpack(p: FloatArray) -> tuple[float, float, float]:
        return (p[0], p[1], p[2]) if n_free else (p[0], p[1], float(n))  # type: ignore[arg-type]

    def resid(p: FloatArray, bb: FloatArray, aa: FloatArray, ss: FloatArray) -> FloatArray:
        mu0, slope, nn = unpack(p)
        k = np.pi / (2.0 * nn * h)
        return (_alpha_model_extended(bb, mu0 - slope * bb, k) - aa) / ss

    lower = [-np.inf, -np.inf, 1e-3][:n_par]
    upper = [np.inf, np.inf, N_MAX][:n_par]
    x0 = np.asarray(p0[:n_par], dtype=float)
    keep = np.ones(b.size, dtype=bool)
    for _ in range(10):  # refit until the set of points below B_c is stable
        if keep.sum() < n_par:
            raise ValueError("bond: too few points left below B_c to fit")
        sol = least_squares(
            resid, x0, args=(b[keep], a[keep], s[keep]), bounds=(lower, upper), method="trf"
        )
        mu0, slope, nn = unpack(sol.x)
        bc = critical_bond(mu0 - slope * b, nn, h)
        new_keep = b <= bc
        x0 = sol.x
        if np.array_equal(new_keep, keep):
            break
        keep = new_keep
    for bi in np.unique(b[~keep]):
        excluded[float(bi)] = f"B above the fitted B_c = {float(np.min(bc[b == bi])):.3g}"
    r = sol.fun
    err = _stderr_from_jac(sol.jac, r, absolute_sigma=alpha_std is not None)
    dof = max(r.size - n_par, 1)
    mu0, slope, nn = unpack(sol.x)
    return WeakeningFrictionFit(
        mu0=float(mu0),
        mu0_stderr=float(err[0]),
        a=float(slope),
        a_stderr=float(err[1]),
        n=float(nn),
        n_stderr=float(err[2]) if n_free else 0.0,
        bonds_used=tuple(float(x) for x in np.unique(b[keep])),
        bonds_excluded=excluded,
        chi2_reduced=float(r @ r / dof),
        n_fixed=not n_free,
    )


def fit_n_constant_friction(
    bond: ArrayLike,
    alpha_deg: ArrayLike,
    mu: float,
    alpha_std: ArrayLike | None = None,
    H_over_d: float = 45.0,
    model: str = "full",
) -> NFit:
    """Fit n at a constant friction ``mu`` (e.g. from :func:`fit_constant_friction`).

    ``model`` is ``"full"`` (the finite root) or ``"small_bond"`` (the expansion).
    Points with NaN alpha are excluded and listed in ``bonds_excluded``. For the
    full root, so are the largest Bond numbers that no fit can keep below its
    B_c: the fit takes every Bond number first, then drops the largest one at a
    time, and keeps the first set whose fitted B_c(mu, n) lies above all of its
    points. Each fit starts at the best n of :data:`N_GRID`, so the answer does
    not depend on a starting value (docs/analysis.md, "The fit of n, without
    its start").
    """
    if model not in ("full", "small_bond"):
        raise ValueError(f"model must be 'full' or 'small_bond', got {model!r}")
    b, a, s, excluded = _prepare_points(bond, alpha_deg, alpha_std)
    if b.size < 1:
        raise ValueError("bond: no usable points to fit n")
    h = float(_positive("H_over_d", H_over_d))
    m = float(mu)

    def predict(nn: float, bb: FloatArray) -> FloatArray:
        k = np.pi / (2.0 * nn * h)
        if model == "full":
            return _alpha_model_extended(bb, np.full_like(bb, m), k)
        return np.degrees(np.arctan(m + (1.0 + m * m) * k * bb))

    def resid(p: FloatArray, bb: FloatArray, aa: FloatArray, ss: FloatArray) -> FloatArray:
        return (predict(float(p[0]), bb) - aa) / ss

    def fit(keep: NDArray[np.bool_]) -> OptimizeResult:
        args = (b[keep], a[keep], s[keep])
        # The best of a log grid of n first: the residual of the full root
        # has more than one minimum in n on a few noisy points, and the
        # optimiser keeps whichever is downhill of its start.
        costs = [float(np.sum(resid(np.array([g]), *args) ** 2)) for g in N_GRID]
        x0 = np.array([N_GRID[int(np.argmin(costs))]])
        return least_squares(resid, x0, args=args, bounds=([1e-3], [N_MAX]))

    keep = np.ones(b.size, dtype=bool)
    if model != "full":
        sol = fit(keep)
        nn = float(sol.x[0])
    else:
        # B_c grows with n, so the points below it are always the smallest
        # Bond numbers. From all of them down: the first set whose fit puts
        # every point of the set below its B_c (a fit that declares the
        # failures at a measured B impossible is kept only when no larger
        # set can be fitted without doing so).
        bonds_desc = np.unique(b)[::-1]
        for top in bonds_desc:
            keep = b <= top
            sol = fit(keep)
            nn = float(sol.x[0])
            bc = float(critical_bond(m, nn, h))
            if top <= bc:
                break
        else:
            raise ValueError("bond: no set of the smallest Bond numbers fits below its B_c")
        for bi in np.unique(b[~keep]):
            excluded[float(bi)] = (
                f"B above the fitted B_c = {bc:.3g}"
                if bi > bc
                else f"every fit with B = {bi:g} in puts its largest B above its B_c"
            )
    r = sol.fun
    err = _stderr_from_jac(sol.jac, r, absolute_sigma=alpha_std is not None)
    return NFit(
        n=nn,
        n_stderr=float(err[0]),
        mu=m,
        model=model,
        bonds_used=tuple(float(x) for x in np.unique(b[keep])),
        bonds_excluded=excluded,
        chi2_reduced=float(r @ r / max(r.size - 1, 1)),
    )
