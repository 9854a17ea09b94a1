"""Table 1 gain design: H-infinity state feedback by LMI, observer, linear consensus
(docs/gain_design.md).

Per axis the plant is ``x' = A x + B u``, ``y = C x`` with state (position, velocity). The LMI is
solved with cvxpy; every result can be checked without cvxpy: :func:`hinf_norm` (Hamiltonian
bisection), :func:`consensus_closed_loop_eigs` and :func:`is_consensus_stable`.

Conventions: ``u = K x`` (the paper's ``-K`` is the ``u = -K x`` convention); followers use
``u_i = K zeta_i`` with ``zeta_i = sum_j a_ij (x_hat_i - x_hat_j) + b_i (x_hat_i - x_0)``, so the
error dynamics are ``A + lambda_k B K`` for every eigenvalue ``lambda_k`` of ``L + B``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm
from scipy.signal import place_poles
from scipy.special import ellipe

from firmware_model.topology import Topology, by_name

# Performance channel of Table 1 (docs/control.md, gain design): z = C1 x + D12 u, disturbance
# w enters through B1.
C1 = np.eye(2)
D12 = np.array([[1.0], [1.0]])
B1 = np.eye(2)

PREFERRED_SOLVERS = ("CLARABEL", "SCS")


class LmiInfeasibleError(ValueError):
    """The H-infinity LMI of Table 1 has no strictly feasible point for the requested data."""


@dataclass(frozen=True, eq=False)
class HinfDesign:
    """Result of an LMI solve: gain ``K = Y P^-1`` (``u = K x``) and the certificate ``P, Y``.

    ``margin`` is the centring variable ``t`` (LMI <= -t I, P >= t I) of :func:`design_hinf_gain`;
    for :func:`minimise_gamma` it is the lower bound imposed on ``P``.
    """

    K: np.ndarray
    P: np.ndarray
    Y: np.ndarray
    gamma: float
    margin: float
    status: str
    solver: str


# --------------------------------------------------------------------------- plant


def plant(w0_radps: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-axis plant ``A = [[0, 1], [-w0^2, 0]]``, ``B = [0; 1]``, ``C = [1, 0]``.

    ``w0 = 0`` is the double integrator; ``w0 = lap_rate_radps(...)`` makes the leader's free
    motion a closed ellipse traversed once per lap.
    """
    w0 = float(w0_radps)
    a = np.array([[0.0, 1.0], [-(w0**2), 0.0]])
    b = np.array([[0.0], [1.0]])
    c = np.array([[1.0, 0.0]])
    return a, b, c


def lap_rate_radps(t_lap_s: float) -> float:
    """``w0 = 2 pi / T_lap`` for a lap time in seconds."""
    if t_lap_s <= 0:
        raise ValueError(f"lap time must be positive, got {t_lap_s}")
    return 2.0 * math.pi / t_lap_s


def ellipse_lap_rate_radps(a_m: float = 120.0, b_m: float = 80.0, speed_mps: float = 20.0) -> float:
    """``w0`` for one lap of an ``a x b`` ellipse at constant speed (paper scale: 0.1980 rad/s)."""
    a, b = max(a_m, b_m), min(a_m, b_m)
    if b <= 0 or speed_mps <= 0:
        raise ValueError("ellipse semi-axes and speed must be positive")
    perimeter = 4.0 * a * float(ellipe(1.0 - (b / a) ** 2))
    return lap_rate_radps(perimeter / speed_mps)


def performance_channel(
    A: np.ndarray, B2: np.ndarray, K: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Closed loop ``(A + B2 K, B1, C1 + D12 K, 0)`` whose H-infinity norm the LMI bounds."""
    K = np.atleast_2d(K)
    return A + B2 @ K, B1, C1 + D12 @ K, np.zeros((C1.shape[0], B1.shape[1]))


# --------------------------------------------------------------------------- LMI (cvxpy)


DESIGN_EXTRA_HINT = (
    "the H-infinity LMI design needs cvxpy, which is an optional extra: "
    "pip install 'formation-sitl[design]' (or pip install cvxpy)"
)


def _cvxpy():
    """cvxpy, or ModuleNotFoundError saying how to install the ``design`` extra."""
    try:
        import cvxpy
    except ImportError:
        raise ModuleNotFoundError(DESIGN_EXTRA_HINT, name="cvxpy") from None
    return cvxpy


def _pick_solver(solver: str | None) -> str:
    cp = _cvxpy()

    installed = cp.installed_solvers()
    if solver is not None:
        if solver.upper() not in installed:
            raise ValueError(f"solver {solver!r} is not installed; installed: {installed}")
        return solver.upper()
    for name in PREFERRED_SOLVERS:
        if name in installed:
            return name
    raise RuntimeError(f"no SDP solver among {PREFERRED_SOLVERS} is installed")


def _hinf_lmi(A: np.ndarray, B2: np.ndarray, P, Y, gamma):
    """The symmetric 6x6 block matrix of Table 1 (affine in P, Y and gamma)."""
    cp = _cvxpy()

    n, nw, nz = A.shape[0], B1.shape[1], C1.shape[0]
    z = C1 @ P + D12 @ Y
    m = cp.bmat(
        [
            [A @ P + P @ A.T + B2 @ Y + Y.T @ B2.T, z.T, B1],
            [z, -gamma * np.eye(nz), np.zeros((nz, nw))],
            [B1.T, np.zeros((nw, nz)), -gamma * np.eye(nw)],
        ]
    )
    return (m + m.T) / 2, n + nz + nw


def _check_plant(A: np.ndarray, B2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    A = np.asarray(A, dtype=float)
    B2 = np.asarray(B2, dtype=float).reshape(A.shape[0], -1)
    if A.shape != (2, 2) or B2.shape != (2, 1):
        raise ValueError(f"Table 1 LMI needs a 2-state, 1-input plant; got A{A.shape}, B{B2.shape}")
    return A, B2


def design_hinf_gain(
    A: np.ndarray,
    B2: np.ndarray,
    gamma: float = 2.0,
    gain_bound: float = 10.0,
    solver: str | None = None,
) -> HinfDesign:
    """Feasp-like centred solution of the Table 1 LMI for a given ``gamma``.

    Maximises ``t`` subject to ``LMI(P, Y) <= -t I``, ``P >= t I`` and ``||[P; Y]||_F <=
    gain_bound`` (the norm bound keeps the centre finite). Raises :class:`LmiInfeasibleError`
    unless ``t > 0`` (strict feasibility). ``K = Y P^-1``.
    """
    cp = _cvxpy()

    A, B2 = _check_plant(A, B2)
    name = _pick_solver(solver)
    P = cp.Variable((2, 2), symmetric=True)
    Y = cp.Variable((1, 2))
    t = cp.Variable()
    lmi, size = _hinf_lmi(A, B2, P, Y, float(gamma))
    constraints = [
        lmi << -t * np.eye(size),
        P >> t * np.eye(2),
        cp.norm(cp.vstack([P, Y]), "fro") <= gain_bound,
    ]
    problem = cp.Problem(cp.Maximize(t), constraints)
    problem.solve(solver=name)
    if problem.status not in ("optimal", "optimal_inaccurate") or t.value is None:
        raise LmiInfeasibleError(
            f"H-infinity LMI (Table 1) with gamma={gamma}: solver {name} returned {problem.status}"
        )
    if t.value <= 1e-9:
        raise LmiInfeasibleError(
            f"H-infinity LMI (Table 1) is infeasible for gamma={gamma} "
            f"(best centring margin t={t.value:.3g} <= 0; the infimum of gamma is ~1.75)"
        )
    p, y = np.array(P.value), np.array(Y.value)
    k = y @ np.linalg.inv(p)
    return HinfDesign(k, p, y, float(gamma), float(t.value), problem.status, name)


def minimise_gamma(
    A: np.ndarray,
    B2: np.ndarray,
    p_min: float = 1e-2,
    y_bound: float = 10.0,
    solver: str | None = None,
) -> HinfDesign:
    """Smallest ``gamma`` of the Table 1 LMI with a bounded gain.

    Adds ``P >= p_min I`` and ``||Y||_2 <= y_bound``, hence ``||K||_2 <= y_bound / p_min``.
    The unbounded infimum (1.7458 double integrator, 1.7565 oscillator) is *not attained*: the
    optimiser drives ``P`` singular and ``|K|`` grows like ``0.71 / p_min`` (~1e7 at
    ``p_min = 0``, where the solver stops). ``p_min = 0`` shows that limit;
    ``p_min = 1e-2`` reaches gamma within 0.05 % of it with ``|K| ~ 71``; ``p_min = 1`` gives 2.48.
    """
    cp = _cvxpy()

    A, B2 = _check_plant(A, B2)
    if p_min < 0 or y_bound <= 0:
        raise ValueError("need p_min >= 0 and y_bound > 0")
    name = _pick_solver(solver)
    P = cp.Variable((2, 2), symmetric=True)
    Y = cp.Variable((1, 2))
    g = cp.Variable()
    lmi, _ = _hinf_lmi(A, B2, P, Y, g)
    constraints = [lmi << 0, P >> p_min * np.eye(2), cp.norm(Y, 2) <= y_bound]
    problem = cp.Problem(cp.Minimize(g), constraints)
    problem.solve(solver=name)
    if problem.status not in ("optimal", "optimal_inaccurate") or g.value is None:
        raise LmiInfeasibleError(
            f"gamma minimisation of the H-infinity LMI (Table 1) with p_min={p_min}, "
            f"y_bound={y_bound}: solver {name} returned {problem.status}"
        )
    p, y = np.array(P.value), np.array(Y.value)
    k = y @ np.linalg.inv(p)
    return HinfDesign(k, p, y, float(g.value), float(p_min), problem.status, name)


# --------------------------------------------------------------------------- independent checks


def _sigma_max(A, B, C, D, w: float) -> float:
    n = A.shape[0]
    g = C @ np.linalg.solve(1j * w * np.eye(n) - A, B) + D
    return float(np.linalg.svd(g, compute_uv=False)[0])


def hinf_norm(
    A_cl: np.ndarray,
    B_w: np.ndarray,
    C_z: np.ndarray,
    D_zw: np.ndarray | None = None,
    rtol: float = 1e-9,
    max_iter: int = 200,
) -> float:
    """H-infinity norm of ``C_z (sI - A_cl)^-1 B_w + D_zw`` (``inf`` if ``A_cl`` is not Hurwitz).

    Boyd-Balakrishnan / Bruinsma-Steinbuch iteration: at a level ``g`` slightly above the lower
    bound, the imaginary eigenvalues ``j w`` of the Hamiltonian are where ``sigma_max = g``; the
    lower bound is raised to the largest ``sigma_max`` at the midpoints until none remain.
    """
    A = np.atleast_2d(np.asarray(A_cl, dtype=float))
    B = np.asarray(B_w, dtype=float).reshape(A.shape[0], -1)
    C = np.asarray(C_z, dtype=float).reshape(-1, A.shape[0])
    D = np.zeros((C.shape[0], B.shape[1])) if D_zw is None else np.atleast_2d(D_zw).astype(float)
    poles = np.linalg.eigvals(A)
    if np.max(poles.real) >= 0:
        return math.inf
    # Initial lower bound: w = 0, w -> inf, and the pole magnitudes (peaks sit near them).
    cands = [0.0, *np.abs(poles)]
    lb = max(
        [float(np.linalg.svd(D, compute_uv=False)[0])] + [_sigma_max(A, B, C, D, w) for w in cands]
    )
    if lb == 0.0:
        return 0.0
    for _ in range(max_iter):
        g = (1.0 + 2.0 * rtol) * lb
        r_inv = np.linalg.inv(g**2 * np.eye(D.shape[1]) - D.T @ D)
        ah = A + B @ r_inv @ D.T @ C
        ham = np.block(
            [
                [ah, B @ r_inv @ B.T],
                [-C.T @ (np.eye(D.shape[0]) + D @ r_inv @ D.T) @ C, -ah.T],
            ]
        )
        lam = np.linalg.eigvals(ham)
        scale = max(1.0, float(np.linalg.norm(ham, 1)))
        w = np.sort(lam.imag[np.abs(lam.real) <= 1e-7 * scale])
        if w.size == 0:
            return 0.5 * (lb + g)
        mids = np.unique(np.abs(0.5 * (w[:-1] + w[1:]))) if w.size > 1 else np.abs(w)
        new_lb = max(_sigma_max(A, B, C, D, float(m)) for m in mids)
        if new_lb <= g:  # spurious near-axis eigenvalues: no level above g exists
            return 0.5 * (max(lb, new_lb) + g)
        lb = new_lb
    raise RuntimeError(f"hinf_norm did not converge in {max_iter} iterations (lb={lb})")


def _laplacian(topology: Topology | np.ndarray | str) -> np.ndarray:
    if isinstance(topology, str):
        topology = by_name(topology)
    if isinstance(topology, Topology):
        return topology.laplacian_plus_b()
    return np.asarray(topology, dtype=float)


def consensus_closed_loop_eigs(
    A: np.ndarray, B2: np.ndarray, K: np.ndarray, laplacian_plus_b: np.ndarray
) -> np.ndarray:
    """``eig(A + lambda_k B2 K)`` for every eigenvalue ``lambda_k`` of ``L + B``.

    Returns a complex array of shape ``(N, n)``, row ``k`` for ``lambda_k`` (complex for the
    directed chain).
    """
    lams = np.linalg.eigvals(_laplacian(laplacian_plus_b))
    bk = np.asarray(B2, dtype=float) @ np.atleast_2d(K)
    return np.array([np.linalg.eigvals(A + lam * bk) for lam in lams])


def is_consensus_stable(
    A: np.ndarray, B2: np.ndarray, K: np.ndarray, laplacian_plus_b: np.ndarray, margin: float = 0.0
) -> bool:
    """True when every ``A + lambda_k B2 K`` has all real parts below ``-margin``."""
    eigs = consensus_closed_loop_eigs(A, B2, K, laplacian_plus_b)
    return bool(np.max(eigs.real) < -margin)


# --------------------------------------------------------------------------- observer, ZOH


def place_observer(
    A: np.ndarray, C: np.ndarray, poles: Sequence[float] = (-4.0, -5.0)
) -> np.ndarray:
    """Luenberger gain ``G_o`` (column) with ``eig(A - G_o C) = poles``, placed on the dual.

    For the Table 1 plant this is ``[9, 20 - w0^2]^T``.
    """
    res = place_poles(np.asarray(A, dtype=float).T, np.atleast_2d(C).T.astype(float), poles)
    return np.asarray(res.gain_matrix).T


def discretise(A: np.ndarray, B: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold ``(F, G)`` from one block exponential ``expm([[A, B], [0, 0]] h)``.

    Valid for singular ``A`` (e.g. the double integrator), unlike ``(F - I) A^-1 B``.
    """
    A = np.atleast_2d(np.asarray(A, dtype=float))
    B = np.asarray(B, dtype=float).reshape(A.shape[0], -1)
    n, m = B.shape
    blk = np.zeros((n + m, n + m))
    blk[:n, :n], blk[:n, n:] = A, B
    e = expm(blk * h)
    return e[:n, :n], e[:n, n:]


def discretise_observer(
    A: np.ndarray, B: np.ndarray, C: np.ndarray, G_o: np.ndarray, h: float
) -> tuple[np.ndarray, np.ndarray]:
    """``(F2, G2)`` for ``x_hat <- F2 x_hat + G2 [u; y]`` (ZOH of ``A - G_o C``, ``[B, G_o]``)."""
    a_o = np.asarray(A, dtype=float) - np.atleast_2d(G_o) @ np.atleast_2d(C)
    return discretise(a_o, np.hstack([np.asarray(B, dtype=float), np.atleast_2d(G_o)]), h)


# --------------------------------------------------------------------------- noisy linear consensus


@dataclass(frozen=True, eq=False)
class ConsensusRun:
    """Outcome of :func:`simulate_linear_consensus`.

    ``tracking_error_m[k, i]`` is ``|p_i - p_0|`` (Euclidean over axes) at step ``k``;
    ``observer_error_m[k, i]`` is ``|p_hat_i - p_i|``.
    """

    t_s: np.ndarray
    tracking_error_m: np.ndarray
    observer_error_m: np.ndarray
    mean_final_error_m: float
    max_observer_error_m: float


def paper_initial_states(w0_radps: float) -> tuple[np.ndarray, np.ndarray]:
    """Leader and follower states ``(axes=2, 2)`` / ``(4, 2, 2)`` about the ellipse centre.

    Positions are the printed initial conditions (docs/control.md, the paper scenario) relative
    to the centre (10, -70); the leader's velocity ``(a w0, 0)`` makes its free motion the
    120 x 80 m ellipse; followers start at rest.
    """
    centre = np.array([10.0, -70.0])
    leader = np.array([[10.0 - centre[0], 120.0 * w0_radps], [10.0 - centre[1], 0.0]])
    pos = np.array([[3.0, 3.0], [4.0, 1.0], [0.0, 2.0], [4.0, 8.0]]) - centre
    followers = np.zeros((4, 2, 2))
    followers[:, :, 0] = pos
    return leader, followers


def simulate_linear_consensus(
    A: np.ndarray,
    B: np.ndarray,
    C: np.ndarray,
    K: np.ndarray,
    G_o: np.ndarray,
    topology: Topology | str,
    rng: np.random.Generator,
    leader_state: np.ndarray,
    follower_states: np.ndarray,
    h: float = 0.01,
    t_end_s: float = 20.0,
    sigma_d: float = 0.01,
    sigma_v: float = 0.05,
) -> ConsensusRun:
    """Noisy observer-based linear consensus of Table 1, per axis, all followers at once.

    ``leader_state`` is ``(axes, n)``, ``follower_states`` ``(N, axes, n)``. Each step:
    ``y_i = C x_i + v`` (``v ~ N(0, sigma_v^2)``); ``u_i = K zeta_i`` from the observer states;
    ``x_i <- F x_i + G u_i + d`` (``d ~ N(0, sigma_d^2)`` on every state); ``x_hat_i <- F2 x_hat_i
    + G2 [u_i; y_i]``; the leader ``x_0 <- F x_0`` is noise-free and known to followers with
    ``b_i > 0``. Observers start at ``[y_i(0), 0, ...]``.
    """
    if isinstance(topology, str):
        topology = by_name(topology)
    adj, bw = topology.adjacency, topology.leader_weights
    F, G = discretise(A, B, h)
    F2, G2 = discretise_observer(A, B, C, G_o, h)
    K = np.atleast_2d(K)
    c = np.atleast_2d(C)
    x0 = np.array(leader_state, dtype=float)
    x = np.array(follower_states, dtype=float)
    n_f, n_ax, n = x.shape
    if x0.shape != (n_ax, n) or n_f != topology.size:
        raise ValueError(f"state shapes {x0.shape}, {x.shape} do not match topology of {n_f}")
    xh = np.zeros_like(x)
    xh[..., 0] = (x @ c.T)[..., 0] + sigma_v * rng.standard_normal((n_f, n_ax))
    deg = adj.sum(axis=1) + bw
    steps = int(round(t_end_s / h))
    track = np.empty((steps + 1, n_f))
    obs = np.empty((steps + 1, n_f))
    for k in range(steps + 1):
        track[k] = np.linalg.norm(x[..., 0] - x0[:, 0], axis=1)
        obs[k] = np.linalg.norm(xh[..., 0] - x[..., 0], axis=1)
        if k == steps:
            break
        y = x @ c.T + sigma_v * rng.standard_normal((n_f, n_ax, c.shape[0]))
        zeta = deg[:, None, None] * xh - np.einsum("ij,jan->ian", adj, xh) - bw[:, None, None] * x0
        u = zeta @ K.T
        x = x @ F.T + u @ G.T + sigma_d * rng.standard_normal(x.shape)
        xh = xh @ F2.T + np.concatenate([u, y], axis=-1) @ G2.T
        x0 = x0 @ F.T
    return ConsensusRun(
        t_s=np.arange(steps + 1) * h,
        tracking_error_m=track,
        observer_error_m=obs,
        mean_final_error_m=float(track[-1].mean()),
        max_observer_error_m=float(obs.max()),
    )


# --------------------------------------------------------------------------- report


def _complex_list(z: Iterable[complex]) -> list[list[float]]:
    return [[float(np.real(v)), float(np.imag(v))] for v in z]


def design_report(
    w0_radps: float,
    topologies: Iterable[str | Topology] = ("paper", "table1", "chain"),
    gamma: float = 2.0,
    gain_bound: float = 10.0,
    solver: str | None = None,
) -> dict:
    """JSON-serialisable summary of the Table 1 design for one plant.

    Keys: the gain and certificate, ``eig(A + B K)`` as ``[re, im]`` pairs, the independent
    H-infinity norm, the bounded-gain minimum gamma, the worst closed-loop real part per
    topology and the observer gain.
    """
    A, B, C = plant(w0_radps)
    d = design_hinf_gain(A, B, gamma=gamma, gain_bound=gain_bound, solver=solver)
    gmin = minimise_gamma(A, B, solver=solver)
    g_o = place_observer(A, C)
    per_topo = {}
    for topo in topologies:
        t = by_name(topo) if isinstance(topo, str) else topo
        eigs = consensus_closed_loop_eigs(A, B, d.K, t.laplacian_plus_b())
        per_topo[t.name] = {
            "eig_L_plus_B": _complex_list(np.linalg.eigvals(t.laplacian_plus_b())),
            "worst_re": float(eigs.real.max()),
            "stable": bool(eigs.real.max() < 0),
        }
    return {
        "w0_radps": float(w0_radps),
        "gamma": float(d.gamma),
        "solver": d.solver,
        "status": d.status,
        "margin_t": d.margin,
        "K": [float(v) for v in d.K.ravel()],
        "P": d.P.tolist(),
        "Y": [float(v) for v in d.Y.ravel()],
        "eig_A_BK": _complex_list(np.linalg.eigvals(A + B @ d.K)),
        "hinf_norm": float(hinf_norm(*performance_channel(A, B, d.K))),
        "gamma_min_bounded": {
            "gamma": gmin.gamma,
            "p_min": gmin.margin,
            "K": [float(v) for v in gmin.K.ravel()],
        },
        "topologies": per_topo,
        "observer_gain": [float(v) for v in g_o.ravel()],
        "observer_poles": _complex_list(np.linalg.eigvals(A - g_o @ C)),
    }
