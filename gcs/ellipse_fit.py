"""Real-time ellipse fitting of the leader's path.

Pipeline of :func:`fit_ellipse` (one window of points, stateless):

1. Input checks: finite, at least ``min_points``, not frozen (all points within
   ``min_extent_m``), not collinear (second principal extent below ``min_width_m``).
2. Halir-Flusser direct least squares (numerically stable form of Fitzgibbon's
   ellipse-specific fit) on centred and scaled data, conic -> (cx, cy, a, b, phi).
3. Outlier rejection: points whose distance to the current fit exceeds
   ``max(outlier_k * 1.4826 * MAD, outlier_min_m)`` are dropped and the direct fit repeated.
4. Arc coverage: 2 pi minus the largest gap between the points' eccentric anomalies around
   the fit, capped by the fit-independent tangent turning of the (time-ordered) track plus
   ``turning_margin_rad``, so that a short arc fitted by a small wrong ellipse is not
   mistaken for a long one.
5. Geometric refinement, ``scipy.optimize.least_squares`` on the signed orthogonal
   distances (foot points by Newton iteration, analytic Jacobian, soft-L1 loss):
   * coverage >= ``full_fit_coverage_rad`` (180 deg): all five parameters (a free fit);
   * below it, the *short-arc rule*: semi-axes and angle are taken from a shape prior and
     only the centre is fitted. A prior from a previous full fit is used down to
     ``min_coverage_rad`` (60 deg); with only the mission ellipse as prior, a free fit is
     preferred down to ``free_fit_min_coverage_rad`` (150 deg) and the rule below; without
     any prior, the fit is invalid below 150 deg ("no_shape_prior");
   * below ``min_coverage_rad``: invalid ("short_arc").
6. Sanity: axes in bounds and RMS residual below ``max_rms_residual_m``.

:class:`SlidingEllipseFitter` keeps a time window of the fused track, runs the pipeline,
keeps the last good fit when an attempt fails, logs and counts the failure reason, and
offers :meth:`SlidingEllipseFitter.current_ellipse` (last good fit, else the mission
ellipse flagged ``FROM_MISSION``).
"""

from __future__ import annotations

import enum
import logging
import math
from collections import Counter
from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np
from scipy.optimize import least_squares

from firmware_model.ellipse import Ellipse

log = logging.getLogger(__name__)

TWO_PI = 2.0 * math.pi


class EllipseFitError(ValueError):
    """A fit that cannot produce an ellipse; ``reason`` is a counter key."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


# --------------------------------------------------------------------------------------------
# Direct (algebraic) fit
# --------------------------------------------------------------------------------------------


def conic_to_ellipse(coeffs: np.ndarray) -> Ellipse:
    """Conic A x^2 + B xy + C y^2 + D x + E y + F = 0 -> ellipse parameters."""
    A, B, C, D, E, F = (float(v) for v in coeffs)
    if A + C < 0:
        A, B, C, D, E, F = -A, -B, -C, -D, -E, -F
    det = 4.0 * A * C - B * B
    if not det > 0:
        raise EllipseFitError("not_ellipse", f"conic is not an ellipse (4AC - B^2 = {det:.3g})")
    x0 = (B * E - 2.0 * C * D) / det
    y0 = (B * D - 2.0 * A * E) / det
    f0 = F + 0.5 * (D * x0 + E * y0)
    lam, vec = np.linalg.eigh(np.array([[A, B / 2.0], [B / 2.0, C]]))
    if not (lam[0] > 0 and f0 < 0):
        raise EllipseFitError("not_ellipse", "conic is an imaginary or point ellipse")
    a = math.sqrt(-f0 / lam[0])
    b = math.sqrt(-f0 / lam[1])
    phi = math.atan2(vec[1, 0], vec[0, 0])
    return Ellipse(x0, y0, a, b, phi).normalised()


def fit_ellipse_direct(x_m: np.ndarray, y_m: np.ndarray) -> Ellipse:
    """Halir-Flusser (1998) direct least-squares ellipse fit on centred, scaled data.

    Raises :class:`EllipseFitError` when the points admit no ellipse.
    """
    x = np.asarray(x_m, dtype=float)
    y = np.asarray(y_m, dtype=float)
    if x.size < 5:
        raise EllipseFitError("too_few_points", f"{x.size} points, need at least 5")
    mx, my = float(np.mean(x)), float(np.mean(y))
    scale = math.sqrt(float(np.mean((x - mx) ** 2 + (y - my) ** 2)) / 2.0)
    if not scale > 0:
        raise EllipseFitError("frozen", "all points coincide")
    u = (x - mx) / scale
    v = (y - my) / scale
    d1 = np.column_stack([u * u, u * v, v * v])
    d2 = np.column_stack([u, v, np.ones_like(u)])
    s1 = d1.T @ d1
    s2 = d1.T @ d2
    s3 = d2.T @ d2
    try:
        t = -np.linalg.solve(s3, s2.T)
    except np.linalg.LinAlgError as exc:
        raise EllipseFitError("collinear", "scatter matrix is singular") from exc
    m = s1 + s2 @ t
    m = np.array([m[2] / 2.0, -m[1], m[0] / 2.0])  # C1^-1 M
    try:
        _, vecs = np.linalg.eig(m)
    except np.linalg.LinAlgError as exc:
        raise EllipseFitError("not_ellipse", "eigen-decomposition failed") from exc
    vecs = np.real(vecs)
    cond = 4.0 * vecs[0] * vecs[2] - vecs[1] ** 2
    candidates = np.flatnonzero(cond > 0)
    if candidates.size == 0:
        raise EllipseFitError("not_ellipse", "no ellipse-specific eigenvector")
    best: np.ndarray | None = None
    best_cost = math.inf
    for k in candidates:
        a1 = vecs[:, k]
        coeffs = np.concatenate([a1, t @ a1])
        cost = float(np.sum((d1 @ a1 + d2 @ (t @ a1)) ** 2) / cond[k])
        if cost < best_cost:
            best, best_cost = coeffs, cost
    assert best is not None
    e = conic_to_ellipse(best)
    return Ellipse(
        mx + scale * e.center_x_m,
        my + scale * e.center_y_m,
        scale * e.semi_major_m,
        scale * e.semi_minor_m,
        e.rotation_rad,
    )


# --------------------------------------------------------------------------------------------
# Geometric distance and refinement
# --------------------------------------------------------------------------------------------


def _to_body(p: np.ndarray, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    c, s = math.cos(p[4]), math.sin(p[4])
    dx, dy = x - p[0], y - p[1]
    return c * dx + s * dy, -s * dx + c * dy


def foot_anomalies(p: np.ndarray, x: np.ndarray, y: np.ndarray, iters: int = 8) -> np.ndarray:
    """Eccentric anomaly of each point's closest point on ellipse ``p`` = (cx, cy, a, b, phi).

    Newton iteration on g(t) = dD/dt / 2 = u a sin t - v b cos t - (a^2 - b^2) sin t cos t,
    D the squared distance, from t0 = atan2(a v, b u); steps are clipped to 0.5 rad and where
    g' <= 0 (near the evolute) a small descent step replaces the Newton step.
    """
    u, v = _to_body(p, x, y)
    a, b = abs(p[2]), abs(p[3])
    t = np.arctan2(a * v, b * u)
    k = a * a - b * b
    for _ in range(iters):
        st, ct = np.sin(t), np.cos(t)
        g = u * a * st - v * b * ct - k * st * ct
        dg = u * a * ct + v * b * st - k * (ct * ct - st * st)
        ok = dg > 1e-12
        step = np.where(ok, g / np.where(ok, dg, 1.0), np.sign(g) * 0.1)
        step = np.clip(step, -0.5, 0.5)
        t = t - step
        if float(np.max(np.abs(step))) < 1e-12:
            break
    return t


def _residuals_and_jac(
    p: np.ndarray, x: np.ndarray, y: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Signed orthogonal distances (outside positive) and their Jacobian d r / d p."""
    t = foot_anomalies(p, x, y)
    a, b, phi = p[2], p[3], p[4]
    c, s = math.cos(phi), math.sin(phi)
    ct, st = np.cos(t), np.sin(t)
    u, v = _to_body(p, x, y)
    nx, ny = b * ct, a * st
    norm = np.hypot(nx, ny)
    nx, ny = nx / norm, ny / norm
    r = nx * (u - a * ct) + ny * (v - b * st)
    jac = np.empty((x.size, 5))
    jac[:, 0] = -(c * nx - s * ny)
    jac[:, 1] = -(s * nx + c * ny)
    jac[:, 2] = -nx * ct
    jac[:, 3] = -ny * st
    jac[:, 4] = nx * b * st - ny * a * ct
    return r, jac


def orthogonal_distances(params: Ellipse, x_m: np.ndarray, y_m: np.ndarray) -> np.ndarray:
    """Signed orthogonal distance of each point to the ellipse (positive outside)."""
    r, _ = _residuals_and_jac(params.as_array(), np.asarray(x_m, float), np.asarray(y_m, float))
    return r


def refine_geometric(
    x_m: np.ndarray,
    y_m: np.ndarray,
    init: Ellipse,
    *,
    fit_shape: bool = True,
    robust_scale_m: float | None = 0.01,
    max_nfev: int = 30,
) -> Ellipse:
    """Geometric (orthogonal-distance) fit starting from ``init``.

    ``fit_shape=False`` fits only the centre and keeps ``init``'s axes and angle (the
    short-arc rule). ``robust_scale_m`` sets the soft-L1 loss scale (``None``: plain least
    squares, solved by Levenberg-Marquardt).
    """
    x = np.asarray(x_m, dtype=float)
    y = np.asarray(y_m, dtype=float)
    p0 = init.as_array()
    idx = np.arange(5) if fit_shape else np.arange(2)
    if x.size < idx.size:
        raise EllipseFitError("too_few_points", f"{x.size} points for {idx.size} parameters")
    cache: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}

    def full(q: np.ndarray) -> np.ndarray:
        p = p0.copy()
        p[idx] = q
        return p

    def evaluate(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        key = q.tobytes()
        if key not in cache:
            cache.clear()
            cache[key] = _residuals_and_jac(full(q), x, y)
        return cache[key]

    def fun(q: np.ndarray) -> np.ndarray:
        return evaluate(q)[0]

    def jac(q: np.ndarray) -> np.ndarray:
        return evaluate(q)[1][:, idx]

    if robust_scale_m is None:
        sol = least_squares(fun, p0[idx], jac=jac, method="lm", max_nfev=max_nfev, x_scale="jac")
    else:
        sol = least_squares(
            fun,
            p0[idx],
            jac=jac,
            method="trf",
            loss="soft_l1",
            f_scale=robust_scale_m,
            max_nfev=max_nfev,
            x_scale="jac",
        )
    if not np.all(np.isfinite(sol.x)):
        raise EllipseFitError("refine_failed", "geometric refinement diverged")
    p = full(sol.x)
    return replace(
        init,
        center_x_m=p[0],
        center_y_m=p[1],
        semi_major_m=p[2],
        semi_minor_m=p[3],
        rotation_rad=p[4],
    ).normalised()


def arc_coverage_rad(params: Ellipse, x_m: np.ndarray, y_m: np.ndarray) -> float:
    """Angular span of the points in eccentric anomaly: 2 pi minus the largest gap."""
    x = np.asarray(x_m, dtype=float)
    y = np.asarray(y_m, dtype=float)
    if x.size < 2:
        return 0.0
    u, v = _to_body(params.as_array(), x, y)
    t = np.sort(np.arctan2(v / params.semi_minor_m, u / params.semi_major_m))
    gaps = np.diff(np.concatenate([t, [t[0] + TWO_PI]]))
    return float(TWO_PI - np.max(gaps))


def path_turning_rad(
    x_m: np.ndarray, y_m: np.ndarray, segments: int = 72, min_chord_m: float = 0.05
) -> float:
    """Range of the tangent direction along a time-ordered track (fit-independent coverage).

    The track is cut into ``segments`` runs of equal point count; their coordinate-wise
    medians (robust to isolated outliers) are joined by chords of at least ``min_chord_m``,
    and the spread of the unwrapped chord headings is returned (2 pi for a closed lap, the
    arc's turning otherwise). On unordered points the value is meaningless and large.
    """
    x = np.asarray(x_m, dtype=float)
    y = np.asarray(y_m, dtype=float)
    if x.size < 4:
        return 0.0
    k = max(2, min(segments, x.size // 5))
    bounds = np.linspace(0, x.size, k + 1).astype(int)
    med = np.array(
        [
            [np.median(x[i:j]), np.median(y[i:j])]
            for i, j in zip(bounds[:-1], bounds[1:], strict=True)
        ]
    )
    taken = [med[0]]
    for m in med[1:]:
        if math.hypot(m[0] - taken[-1][0], m[1] - taken[-1][1]) >= min_chord_m:
            taken.append(m)
    if len(taken) < 3:
        return 0.0
    chords = np.diff(np.array(taken), axis=0)
    heading = np.unwrap(np.arctan2(chords[:, 1], chords[:, 0]))
    # Chord headings sample the tangent between the medians; add the turning of the two
    # half-chords at the ends so that an arc of span S reads ~S, not S minus one chord.
    span = float(np.max(heading) - np.min(heading))
    span += abs(float(heading[-1] - heading[0])) / (heading.size - 1)
    return min(span, TWO_PI)


# --------------------------------------------------------------------------------------------
# Full pipeline
# --------------------------------------------------------------------------------------------


class FitMethod(str, enum.Enum):
    """How a fit was obtained."""

    NONE = "none"
    ALGEBRAIC = "algebraic"
    GEOMETRIC = "geometric"
    CENTRE_ONLY = "centre_only"


@dataclass(frozen=True)
class FitConfig:
    """Thresholds of the fitting pipeline (see module docstring)."""

    min_points: int = 20
    min_extent_m: float = 0.05
    """Frozen body: all points inside a box this large."""
    min_width_m: float = 0.01
    """Collinear: RMS spread across the principal direction below this."""
    refine: bool = True
    """Geometric refinement after the direct fit (False: the plain Halir-Flusser result)."""
    short_arc_rule: bool = True
    """Below full_fit_coverage_rad, fit the centre only with the prior's axes and angle."""
    full_fit_coverage_rad: float = math.radians(180.0)
    """From this coverage on, all five parameters are fitted whatever the prior."""
    free_fit_min_coverage_rad: float = math.radians(150.0)
    """With only the mission (or no) prior, a free fit is used from this coverage on."""
    min_coverage_rad: float = math.radians(60.0)
    """Below this coverage no fit is attempted ("short_arc")."""
    turning_margin_rad: float = math.radians(15.0)
    """Coverage is capped at the track's tangent turning plus this margin (the two differ by
    the ellipse's eccentricity; a half lap turns exactly pi)."""
    robust_scale_m: float | None = 0.01
    outlier_k: float = 5.0
    outlier_min_m: float = 0.02
    outlier_passes: int = 2
    max_rms_residual_m: float = 0.05
    min_axis_m: float = 0.1
    max_axis_m: float = 100.0
    max_nfev: int = 30


class FitResult(NamedTuple):
    """Outcome of one fit attempt.

    When ``valid`` is False the ellipse fields hold the ellipse the caller should keep using
    (last good fit or mission) or NaN if there is none; ``reason`` says why.
    """

    ellipse: Ellipse
    """The fitted ellipse (its plane's height: the points' mean altitude)."""
    rms_residual_m: float
    arc_coverage_rad: float
    n_points: int
    valid: bool
    reason: str
    method: FitMethod = FitMethod.NONE
    n_outliers: int = 0
    t_s: float = math.nan


def _failure(
    reason: str,
    n: int,
    fallback: Ellipse | None,
    coverage: float = 0.0,
    t_s: float = math.nan,
) -> FitResult:
    e = fallback if fallback is not None else Ellipse(*(math.nan,) * 5, center_z_m=math.nan)
    return FitResult(e, math.nan, coverage, n, False, reason, FitMethod.NONE, 0, t_s)


def _robust_threshold(d: np.ndarray, cfg: FitConfig) -> float:
    mad = float(np.median(np.abs(d - np.median(d))))
    return max(cfg.outlier_k * 1.4826 * mad, cfg.outlier_min_m)


def fit_ellipse(
    x_m: np.ndarray,
    y_m: np.ndarray,
    z_m: np.ndarray | None = None,
    *,
    config: FitConfig | None = None,
    shape_prior: Ellipse | None = None,
    prior_is_mission: bool = False,
    fallback: Ellipse | None = None,
    t_s: float = math.nan,
) -> FitResult:
    """Fit one window of points (stateless pipeline, see module docstring).

    ``shape_prior`` supplies axes and angle for the short-arc rule (and its centre as a
    starting point); ``prior_is_mission`` marks it as the commanded mission ellipse rather
    than a previous full fit, which lets a free fit win from ``free_fit_min_coverage_rad``.
    ``fallback`` fills an invalid result's ellipse fields.
    """
    cfg = config if config is not None else FitConfig()
    x = np.asarray(x_m, dtype=float).ravel()
    y = np.asarray(y_m, dtype=float).ravel()
    n = x.size
    if y.size != n:
        raise ValueError(f"x and y differ in length ({n} vs {y.size})")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        return _failure("non_finite", n, fallback, t_s=t_s)
    if n < max(cfg.min_points, 5):
        return _failure("too_few_points", n, fallback, t_s=t_s)
    if max(np.ptp(x), np.ptp(y)) < cfg.min_extent_m:
        return _failure("frozen", n, fallback, t_s=t_s)
    xy = np.column_stack([x - x.mean(), y - y.mean()])
    sv = np.linalg.svd(xy, compute_uv=False)
    if sv[1] / math.sqrt(n) < cfg.min_width_m:
        return _failure("collinear", n, fallback, t_s=t_s)
    cz = float(np.mean(z_m)) if z_m is not None and np.size(z_m) else 0.0
    if not math.isfinite(cz):
        return _failure("non_finite", n, fallback, t_s=t_s)

    # Direct fit with residual-based outlier rejection.
    keep = np.ones(n, dtype=bool)
    try:
        est = fit_ellipse_direct(x, y)
        for _ in range(cfg.outlier_passes):
            d = orthogonal_distances(est, x, y)
            new_keep = np.abs(d) <= _robust_threshold(d[keep], cfg)
            if np.array_equal(new_keep, keep) or new_keep.sum() < max(cfg.min_points, 5):
                break
            keep = new_keep
            est = fit_ellipse_direct(x[keep], y[keep])
    except EllipseFitError as exc:
        if not (cfg.short_arc_rule and shape_prior is not None):
            return _failure(exc.reason, n, fallback, t_s=t_s)
        est = None
    est_valid = (
        est is not None
        and cfg.min_axis_m <= est.semi_minor_m
        and est.semi_major_m <= cfg.max_axis_m
    )

    method = FitMethod.ALGEBRAIC
    # Coverage around the direct fit, capped by the fit-independent turning of the track: a
    # short arc also fits a small wrong ellipse, around which it would look long.
    turning_cap = path_turning_rad(x, y) + cfg.turning_margin_rad
    coverage = 0.0
    if est is not None and est_valid:
        coverage = min(arc_coverage_rad(est, x[keep], y[keep]), turning_cap)
    result: Ellipse | None = est if est_valid else None
    if not cfg.short_arc_rule or (est_valid and coverage >= cfg.full_fit_coverage_rad):
        free_fit = True
    elif shape_prior is not None and not prior_is_mission:
        free_fit = False
    elif est_valid and coverage >= cfg.free_fit_min_coverage_rad:
        free_fit = True
    elif shape_prior is not None:
        free_fit = False
    else:
        reason = "short_arc" if coverage < cfg.min_coverage_rad else "no_shape_prior"
        return _failure(reason, n, fallback, coverage, t_s)
    try:
        if free_fit:
            if est is None or not est_valid:
                return _failure("not_ellipse", n, fallback, coverage, t_s)
            if cfg.refine:
                result = refine_geometric(
                    x[keep],
                    y[keep],
                    est,
                    fit_shape=True,
                    robust_scale_m=cfg.robust_scale_m,
                    max_nfev=cfg.max_nfev,
                )
                method = FitMethod.GEOMETRIC
        else:
            assert shape_prior is not None
            # Fixed shape: try the prior's centre and the direct fit's centre, keep the best.
            starts = [shape_prior]
            if est is not None and est_valid:
                starts.append(
                    replace(shape_prior, center_x_m=est.center_x_m, center_y_m=est.center_y_m)
                )
            best_cost = math.inf
            for start in starts:
                cand = refine_geometric(
                    x[keep],
                    y[keep],
                    start,
                    fit_shape=False,
                    robust_scale_m=cfg.robust_scale_m,
                    max_nfev=cfg.max_nfev,
                )
                cost = float(
                    np.sum(
                        np.minimum(
                            orthogonal_distances(cand, x[keep], y[keep]) ** 2, cfg.outlier_min_m**2
                        )
                    )
                )
                if cost < best_cost:
                    result, best_cost = cand, cost
            method = FitMethod.CENTRE_ONLY
    except EllipseFitError as exc:
        return _failure(exc.reason, n, fallback, coverage, t_s)
    assert result is not None
    # Final inlier set and statistics against the final ellipse.
    d = orthogonal_distances(result, x, y)
    inl = np.abs(d) <= _robust_threshold(d[keep], cfg)
    coverage = min(arc_coverage_rad(result, x[inl], y[inl]), turning_cap)
    rms = float(np.sqrt(np.mean(d[inl] ** 2))) if inl.any() else math.inf
    if method is FitMethod.CENTRE_ONLY and coverage < cfg.min_coverage_rad:
        return _failure("short_arc", n, fallback, coverage, t_s)
    if not (cfg.min_axis_m <= result.semi_minor_m and result.semi_major_m <= cfg.max_axis_m):
        return _failure("axes_out_of_bounds", n, fallback, coverage, t_s)
    if not rms <= cfg.max_rms_residual_m:
        return _failure("high_residual", n, fallback, coverage, t_s)
    values = result.as_array()
    if not np.all(np.isfinite(values)):
        return _failure("non_finite", n, fallback, coverage, t_s)
    ellipse = replace(result, center_z_m=cz)
    return FitResult(ellipse, rms, coverage, n, True, "ok", method, int(n - inl.sum()), t_s)


# --------------------------------------------------------------------------------------------
# Sliding-window fitter
# --------------------------------------------------------------------------------------------


class EllipseSource(str, enum.Enum):
    """Where :meth:`SlidingEllipseFitter.current_ellipse` got its ellipse."""

    FITTED = "fitted"
    FROM_MISSION = "from_mission"
    NONE = "none"


class CurrentEllipse(NamedTuple):
    """The ellipse to broadcast now."""

    ellipse: Ellipse | None
    source: EllipseSource
    fit_time_s: float | None


@dataclass(frozen=True)
class SlidingFitterConfig:
    """Window of the sliding fitter."""

    window_s: float = 35.0
    """Long enough for one lap (3 x 2 m ellipse at 0.5 m/s: 31.7 s)."""
    min_interval_s: float = 1.0 / 30.0
    """Decimation: a point is kept only this long after the previous kept one."""
    max_points: int = 1200
    """Further stride decimation at fit time above this count."""
    max_staleness_s: float = 1.0
    """The newest point must be at most this old, or the body is considered gone."""
    fit: FitConfig = FitConfig()


class SlidingEllipseFitter:
    """Sliding-window ellipse fitter over the leader's fused track (explicit times)."""

    def __init__(
        self, config: SlidingFitterConfig | None = None, mission: Ellipse | None = None
    ) -> None:
        self.config = config if config is not None else SlidingFitterConfig()
        self.mission = mission.normalised() if mission is not None else None
        cap = int(math.ceil(self.config.window_s / max(self.config.min_interval_s, 1e-3))) + 8
        self._buf = np.empty((max(cap, 16), 4))
        self._start = 0
        self._end = 0
        self.last_good: FitResult | None = None
        self.last_full_fit: FitResult | None = None
        self.last_result: FitResult | None = None
        self.reason_counts: Counter[str] = Counter()
        self.rejected_points: Counter[str] = Counter()
        self._last_reason = "ok"

    @property
    def n_points(self) -> int:
        """Points currently in the window."""
        return self._end - self._start

    def window(self) -> np.ndarray:
        """Copy of the window, rows (t_s, x_m, y_m, z_m)."""
        return self._buf[self._start : self._end].copy()

    @property
    def newest_time_s(self) -> float | None:
        """Time of the newest point in the window (None when empty)."""
        return float(self._buf[self._end - 1, 0]) if self.n_points else None

    def reset_window(self) -> None:
        """Drop every point (e.g. the mocap clock restarted); fits and priors are kept."""
        self._start = self._end = 0

    def add(self, t_s: float, pos_m: np.ndarray) -> bool:
        """Offer a track point (x, y[, z]); returns True if it entered the window."""
        p = np.asarray(pos_m, dtype=float).ravel()
        if p.size not in (2, 3):
            raise ValueError(f"position needs 2 or 3 components, got {p.size}")
        if not (math.isfinite(t_s) and np.all(np.isfinite(p))):
            self.rejected_points["non_finite"] += 1
            log.debug("ellipse fitter: dropped non-finite point at t=%s", t_s)
            return False
        if self.n_points:
            last_t = self._buf[self._end - 1, 0]
            if t_s < last_t:
                self.rejected_points["out_of_order"] += 1
                return False
            if t_s - last_t < self.config.min_interval_s:
                return False
        if self._end == self._buf.shape[0]:
            n = self.n_points
            if n >= self._buf.shape[0] // 2:
                self._buf = np.concatenate([self._buf, np.empty_like(self._buf)])
            self._buf[:n] = self._buf[self._start : self._end]
            self._start, self._end = 0, n
        z = p[2] if p.size == 3 else 0.0
        self._buf[self._end] = (t_s, p[0], p[1], z)
        self._end += 1
        return True

    def _expire(self, now_s: float) -> None:
        t = self._buf[self._start : self._end, 0]
        self._start += int(np.searchsorted(t, now_s - self.config.window_s, side="left"))

    def _shape_prior(self) -> tuple[Ellipse | None, bool]:
        """(prior, is_mission): shape of the last full fit with the latest centre, else the
        mission ellipse."""
        if self.last_full_fit is not None:
            prior = self.last_full_fit.ellipse
            if self.last_good is not None:
                good = self.last_good.ellipse
                prior = replace(prior, center_x_m=good.center_x_m, center_y_m=good.center_y_m)
            return prior, False
        return self.mission, True

    def _fallback(self) -> Ellipse | None:
        return self.current_ellipse().ellipse

    def fit(self, now_s: float) -> FitResult:
        """Fit the window ending at ``now_s``; on failure keep the last good fit."""
        self._expire(now_s)
        n = self.n_points
        if n == 0:
            result = _failure("window_empty", 0, self._fallback(), t_s=now_s)
        elif now_s - self._buf[self._end - 1, 0] > self.config.max_staleness_s:
            result = _failure("stale", n, self._fallback(), t_s=now_s)
        else:
            w = self._buf[self._start : self._end]
            stride = max(1, int(math.ceil(n / self.config.max_points)))
            w = w[::stride]
            prior, is_mission = self._shape_prior()
            result = fit_ellipse(
                w[:, 1],
                w[:, 2],
                w[:, 3],
                config=self.config.fit,
                shape_prior=prior,
                prior_is_mission=is_mission,
                fallback=self._fallback(),
                t_s=now_s,
            )
        self.reason_counts[result.reason] += 1
        if result.valid:
            self.last_good = result
            # Only a fit over at least full_fit_coverage_rad becomes the trusted shape prior.
            full = result.arc_coverage_rad >= self.config.fit.full_fit_coverage_rad
            if full and result.method in (FitMethod.GEOMETRIC, FitMethod.ALGEBRAIC):
                self.last_full_fit = result
            if self._last_reason != "ok":
                log.info("ellipse fit recovered at t=%.3f s", now_s)
        elif result.reason != self._last_reason:
            log.warning(
                "ellipse fit invalid at t=%.3f s: %s (n=%d); keeping %s",
                now_s,
                result.reason,
                n,
                self.current_ellipse().source.value,
            )
        self._last_reason = result.reason
        self.last_result = result
        return result

    def current_ellipse(self) -> CurrentEllipse:
        """Last good fit, else the mission ellipse (``FROM_MISSION``), else nothing."""
        if self.last_good is not None:
            return CurrentEllipse(self.last_good.ellipse, EllipseSource.FITTED, self.last_good.t_s)
        if self.mission is not None:
            return CurrentEllipse(self.mission, EllipseSource.FROM_MISSION, None)
        return CurrentEllipse(None, EllipseSource.NONE, None)
