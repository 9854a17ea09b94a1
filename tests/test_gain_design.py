"""Table 1 gain design (docs/gain_design.md): LMI solve, independent H-inf check, observer, ZOH,
consensus."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize_scalar
from scipy.signal import cont2discrete

from firmware_model import gain_design as gd
from firmware_model.topology import by_name

W0_LAP = gd.ellipse_lap_rate_radps()  # paper scale: 120 x 80 m ellipse at 20 m/s
TOPOLOGIES = ("paper", "table1", "chain")

# Reference values of docs/gain_design.md (gamma = 2, feasp-like centre, ||[P; Y]||_F <= 10).
EXPECTED = {
    0.0: {"K": [-5.145, -7.346], "eig": [-6.562, -0.784], "hinf": 1.760, "inf": 1.7458},
    W0_LAP: {"K": [-5.275, -7.478], "eig": [-6.682, -0.795], "hinf": 1.766, "inf": 1.7565},
}


@pytest.fixture(scope="module", params=sorted(EXPECTED), ids=["double_integrator", "oscillator"])
def design(request):
    w0 = request.param
    a, b, c = gd.plant(w0)
    return w0, a, b, c, gd.design_hinf_gain(a, b, gamma=2.0)


def _lmi_matrix(a, b2, p, y, gamma):
    z = gd.C1 @ p + gd.D12 @ y
    return np.block(
        [
            [a @ p + p @ a.T + b2 @ y + y.T @ b2.T, z.T, gd.B1],
            [z, -gamma * np.eye(2), np.zeros((2, 2))],
            [gd.B1.T, np.zeros((2, 2)), -gamma * np.eye(2)],
        ]
    )


def test_plant_and_lap_rate():
    a, b, c = gd.plant(0.5)
    np.testing.assert_array_equal(a, [[0.0, 1.0], [-0.25, 0.0]])
    np.testing.assert_array_equal(b, [[0.0], [1.0]])
    np.testing.assert_array_equal(c, [[1.0, 0.0]])
    assert abs(W0_LAP - 2 * np.pi * 20.0 / 634.62) < 1e-4 * W0_LAP
    assert abs(W0_LAP - 0.1980) < 1e-4
    with pytest.raises(ValueError):
        gd.lap_rate_radps(0.0)


def test_lmi_gain_matches_spec(design):
    w0, a, b, _, d = design
    exp = EXPECTED[w0]
    assert d.status == "optimal" and d.margin > 0
    np.testing.assert_allclose(d.K.ravel(), exp["K"], rtol=0.05)
    np.testing.assert_allclose(np.sort(np.linalg.eigvals(a + b @ d.K).real), exp["eig"], rtol=0.05)
    # The returned certificate satisfies the LMI strictly, checked with numpy alone.
    assert np.max(np.linalg.eigvalsh(_lmi_matrix(a, b, d.P, d.Y, 2.0))) < -0.5 * d.margin
    assert np.min(np.linalg.eigvalsh(d.P)) > 0
    np.testing.assert_allclose(d.K, d.Y @ np.linalg.inv(d.P))


def test_independent_hinf_norm_below_gamma(design):
    w0, a, b, _, d = design
    norm = gd.hinf_norm(*gd.performance_channel(a, b, d.K))
    assert norm < d.gamma
    assert norm == pytest.approx(EXPECTED[w0]["hinf"], abs=5e-3)
    # The norm is an infimum-respecting value: no gain beats the LMI infimum.
    assert norm > EXPECTED[w0]["inf"]


def test_infeasible_gamma_raises_with_named_problem():
    a, b, _ = gd.plant(0.0)
    with pytest.raises(gd.LmiInfeasibleError, match=r"Table 1.*gamma=1\.5"):
        gd.design_hinf_gain(a, b, gamma=1.5)


@pytest.mark.parametrize("w0", sorted(EXPECTED))
def test_minimise_gamma_infimum_not_attained(w0):
    a, b, _ = gd.plant(w0)
    inf = EXPECTED[w0]["inf"]
    limit = gd.minimise_gamma(a, b, p_min=0.0)
    assert limit.gamma == pytest.approx(inf, abs=1e-3)
    assert np.linalg.norm(limit.K) > 1e4  # P goes singular: the infimum needs an unbounded gain
    bounded = gd.minimise_gamma(a, b, p_min=1e-2, y_bound=10.0)
    assert inf - 1e-4 < bounded.gamma < inf + 5e-3
    assert np.linalg.norm(bounded.K, 2) <= 10.0 / 1e-2
    assert gd.hinf_norm(*gd.performance_channel(a, b, bounded.K)) <= bounded.gamma * (1 + 1e-5)
    coarse = gd.minimise_gamma(a, b, p_min=1.0)
    assert coarse.gamma > 2.0 > bounded.gamma


def _sorted_spectrum(eigs: np.ndarray) -> np.ndarray:
    """Eigenvalues by real part (rounded: a conjugate pair's real parts differ by 1e-15), then
    imaginary part."""
    return eigs[np.lexsort((eigs.imag, np.round(eigs.real, 9)))]


@pytest.mark.parametrize("name", TOPOLOGIES)
def test_gain_stabilises_consensus_for_every_eigenvalue(design, name):
    _, a, b, _, d = design
    lpb = by_name(name).laplacian_plus_b()
    eigs = gd.consensus_closed_loop_eigs(a, b, d.K, lpb)
    assert eigs.shape == (4, 2)
    assert gd.is_consensus_stable(a, b, d.K, lpb, margin=0.6)
    # Same spectrum as the full stacked error system I (x) A + (L+B) (x) B K.
    full = np.kron(np.eye(4), a) + np.kron(lpb, b @ d.K)
    np.testing.assert_allclose(
        _sorted_spectrum(np.linalg.eigvals(full)), _sorted_spectrum(eigs.ravel()), atol=1e-8
    )
    # The opposite sign convention must be detected as unstable.
    assert not gd.is_consensus_stable(a, b, -d.K, lpb)


def test_chain_has_complex_laplacian_eigenvalues():
    a, b, _ = gd.plant(0.0)
    k = gd.design_hinf_gain(a, b).K
    lams = np.linalg.eigvals(by_name("chain").laplacian_plus_b())
    assert np.max(np.abs(lams.imag)) > 0.9
    assert np.max(gd.consensus_closed_loop_eigs(a, b, k, "chain").real) == pytest.approx(
        -0.664, abs=0.03
    )


@pytest.mark.parametrize("w0", [0.0, W0_LAP, 1.3])
def test_observer_gain(w0):
    a, _, c = gd.plant(w0)
    g_o = gd.place_observer(a, c)
    assert g_o.shape == (2, 1)
    np.testing.assert_allclose(g_o.ravel(), [9.0, 20.0 - w0**2], atol=1e-9)
    np.testing.assert_allclose(np.sort(np.linalg.eigvals(a - g_o @ c).real), [-5.0, -4.0])


@pytest.mark.parametrize("h", [0.01, 0.1, 1.0])
def test_discretise_double_integrator_closed_form(h):
    a, b, _ = gd.plant(0.0)
    f, g = gd.discretise(a, b, h)
    np.testing.assert_allclose(f, [[1.0, h], [0.0, 1.0]], atol=1e-14)
    np.testing.assert_allclose(g, [[h**2 / 2], [h]], atol=1e-14)


@pytest.mark.parametrize("w0", [W0_LAP, 2.0])
def test_discretise_matches_scipy(w0):
    a, b, c = gd.plant(w0)
    h = 0.01
    f, g = gd.discretise(a, b, h)
    fs, gs, *_ = cont2discrete((a, b, c, np.zeros((1, 1))), h, method="zoh")
    np.testing.assert_allclose(f, fs, atol=1e-13)
    np.testing.assert_allclose(g, gs, atol=1e-13)
    g_o = gd.place_observer(a, c)
    f2, g2 = gd.discretise_observer(a, b, c, g_o, h)
    bo = np.hstack([b, g_o])
    f2s, g2s, *_ = cont2discrete((a - g_o @ c, bo, c, np.zeros((1, 2))), h, method="zoh")
    assert g2.shape == (2, 2)
    np.testing.assert_allclose(f2, f2s, atol=1e-13)
    np.testing.assert_allclose(g2, g2s, atol=1e-13)


def _sweep_norm(a, b, c, d):
    """Brute-force sup over a dense log grid, refined by a bounded scalar search."""
    n = a.shape[0]
    poles = np.linalg.eigvals(a)
    grid = np.unique(np.concatenate([[0.0], np.logspace(-3, 3, 4000), np.abs(poles.imag)]))

    def sig(w):
        return np.linalg.svd(c @ np.linalg.solve(1j * w * np.eye(n) - a, b) + d, compute_uv=False)[
            0
        ]

    vals = np.array([sig(w) for w in grid])
    best = float(vals.max())
    for i in np.argsort(vals)[-3:]:
        lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]
        if hi > lo:
            r = minimize_scalar(
                lambda w: -sig(w), bounds=(lo, hi), method="bounded", options={"xatol": 1e-12}
            )
            best = max(best, -float(r.fun))
    return max(best, float(np.linalg.svd(d, compute_uv=False)[0]))


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 5),
    m=st.integers(1, 3),
    p=st.integers(1, 3),
    with_d=st.booleans(),
)
def test_hinf_norm_matches_frequency_sweep(seed, n, m, p, with_d):
    rng = np.random.default_rng(seed)
    mat = rng.standard_normal((n, n))
    a = mat - (np.max(np.linalg.eigvals(mat).real) + rng.uniform(0.05, 2.0)) * np.eye(n)
    b, c = rng.standard_normal((n, m)), rng.standard_normal((p, n))
    d = rng.standard_normal((p, m)) if with_d else np.zeros((p, m))
    ref = _sweep_norm(a, b, c, d)
    assert gd.hinf_norm(a, b, c, d) == pytest.approx(ref, rel=1e-6)


@pytest.mark.parametrize("zeta", [0.05, 0.2, 0.5])
def test_hinf_norm_analytic_resonance(zeta):
    w = 3.0
    a = np.array([[0.0, 1.0], [-(w**2), -2 * zeta * w]])
    b, c = np.array([[0.0], [w**2]]), np.array([[1.0, 0.0]])
    assert gd.hinf_norm(a, b, c) == pytest.approx(1 / (2 * zeta * np.sqrt(1 - zeta**2)), rel=1e-8)
    assert gd.hinf_norm(np.array([[0.5]]), [[1.0]], [[1.0]]) == np.inf


def _run(w0, seed, topo="paper", **kw):
    a, b, c = gd.plant(w0)
    k = gd.design_hinf_gain(a, b).K
    leader, followers = gd.paper_initial_states(w0)
    rng = np.random.default_rng(seed)
    return gd.simulate_linear_consensus(
        a, b, c, k, gd.place_observer(a, c), topo, rng, leader, followers, **kw
    )


def test_linear_consensus_reproducible_and_converges():
    r1, r2, r3 = _run(W0_LAP, 7), _run(W0_LAP, 7), _run(W0_LAP, 8)
    np.testing.assert_array_equal(r1.tracking_error_m, r2.tracking_error_m)
    assert r1.mean_final_error_m == r2.mean_final_error_m
    assert not np.array_equal(r1.tracking_error_m, r3.tracking_error_m)
    assert r1.t_s[-1] == pytest.approx(20.0) and r1.tracking_error_m.shape == (2001, 4)
    assert r1.tracking_error_m[0].min() > 5.0  # starts far from the leader
    for r in (r1, r3):
        assert r.mean_final_error_m < 0.4
        assert r.tracking_error_m[-500:].mean() < 0.3
        assert r.max_observer_error_m < 0.4


def test_linear_consensus_noise_free_error_is_discretisation_lag():
    coarse = _run(W0_LAP, 0, sigma_d=0.0, sigma_v=0.0)
    fine = _run(W0_LAP, 0, sigma_d=0.0, sigma_v=0.0, h=0.001)
    # Holding y over a step lags the observer by O(h): the residual error shrinks ~10x with h.
    assert 0.05 < coarse.mean_final_error_m < 0.2
    assert fine.mean_final_error_m < 0.2 * coarse.mean_final_error_m
    still = _run(0.0, 0, sigma_d=0.0, sigma_v=0.0)  # stationary leader: exact convergence
    assert still.mean_final_error_m < 1e-3


def test_design_report_is_json_and_consistent():
    rep = gd.design_report(0.0, TOPOLOGIES)
    back = json.loads(json.dumps(rep))
    assert back["K"] == pytest.approx(EXPECTED[0.0]["K"], rel=0.05)
    assert back["hinf_norm"] < back["gamma"] == 2.0
    assert set(back["topologies"]) == set(TOPOLOGIES)
    assert all(t["stable"] and t["worst_re"] < -0.6 for t in back["topologies"].values())
    assert back["topologies"]["paper"]["worst_re"] == pytest.approx(-0.708, abs=0.03)
    assert back["observer_gain"] == pytest.approx([9.0, 20.0])
    assert back["gamma_min_bounded"]["gamma"] == pytest.approx(1.7466, abs=2e-3)
