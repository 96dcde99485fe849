"""Theorems 1 and 2 of Roy & Kar, the exact delay margin, and the ``theory`` command glue."""

from __future__ import annotations

import json
import math
from math import factorial

import numpy as np
import pytest
from scipy.linalg import solve_continuous_lyapunov

from controller.errors import ConfigError
from controller.matrices import require_hurwitz
from controller.theory import (
    XI_THEOREM1,
    Certificate2,
    ad2_integral,
    axis_delay_margin,
    check_certificate1,
    check_certificate2,
    exact_delay_margin,
    kbar_of,
    omega_poly,
    theorem1_h_max,
    theorem2_admissible,
    theorem2_best_varsigma,
    theorem2_h_max,
    theta_matrix,
    validate_gains,
)
from harness.report.text import format_sweep_markdown, format_theory_report
from harness.theory import (
    empirical_margin_bisect,
    load_gain_file,
    theory_report,
    theory_sweep,
)

I2 = np.eye(2)


# ----------------------------------------------------------------------------- Theorem 1
@pytest.fixture(scope="module")
def t1_default():
    return theorem1_h_max(25.0 * I2, 10.0 * I2, starts=3)


def test_theorem1_certificate_passes_at_h_max_and_fails_just_above(t1_default):
    r = t1_default
    k1, k2 = 25.0 * I2, 10.0 * I2
    assert 0.0 < r.h_max_s < r.h_fail_s <= r.h_max_s * (1 + 1e-9)
    assert check_certificate1(k1, k2, r.h_max_s, r.certificate) > 0.0
    assert r.lambda_min > 0.0
    assert check_certificate1(k1, k2, r.h_max_s * (1 + 1e-3), r.certificate) <= 0.0
    assert r.certificate.xi == XI_THEOREM1 and r.certificate.beta > 0
    assert np.allclose(r.certificate.P, solve_continuous_lyapunov(np.block([[0 * I2, I2], [-k1, -k2]]).T, -r.certificate.Q))
    assert r.starts == 3 and r.agreeing_starts >= 2


def test_theorem1_non_commuting_gains_certificate():
    k1 = np.array([[25.0, 5.0], [5.0, 16.0]])
    k2 = np.array([[10.0, -2.0], [-2.0, 6.0]])
    r = theorem1_h_max(k1, k2, starts=1, max_evals=600)
    assert r.h_max_s > 0.0
    assert check_certificate1(k1, k2, r.h_max_s, r.certificate) > 0.0
    assert check_certificate1(k1, k2, r.h_max_s * (1 + 1e-3), r.certificate) <= 0.0


def _brute_force_theorem1(k1: float, k2: float) -> float:
    """Grid over diagonal Q = diag(1, q), D = diag(1, d) and β (independent of the module)."""
    a = np.array([[0.0, 1.0], [-k1, -k2]])
    a1 = np.array([[0.0, 1.0], [0.0, 0.0]])
    b1 = np.array([[0.0, 0.0], [-k1, -k2]])
    best = 0.0
    for q2 in np.logspace(-3, 2, 26):
        q = np.diag([1.0, q2])
        p = solve_continuous_lyapunov(a.T, -q)
        for d2 in np.logspace(-3, 3, 26):
            dm = np.diag([1.0, d2])
            di = np.linalg.inv(dm)
            g = p @ b1 @ (a1 @ di @ a1.T + b1 @ di @ b1.T + di) @ b1.T @ p
            for beta in np.logspace(-5, 1, 61):
                # largest h with Q - βG - (1+ξ)h²/β D >= 0: h² = β·λ_min(D^{-1/2}(Q-βG)D^{-1/2})/(1+ξ)
                dh = np.diag(np.diag(dm) ** -0.5)
                mu = float(np.min(np.linalg.eigvalsh(dh @ (q - beta * g) @ dh)))
                if mu > 0:
                    best = max(best, math.sqrt(beta * mu / (1.0 + XI_THEOREM1)))
    return best


def test_theorem1_search_beats_brute_force_scalar():
    k1, k2 = 25.0, 10.0
    brute = _brute_force_theorem1(k1, k2)
    r = theorem1_h_max([[k1]], [[k2]], starts=2)
    assert brute > 0.0
    assert r.h_max_s >= 0.99 * brute


@pytest.mark.parametrize("zeta", [0.7, 1.0])
def test_h_max_shrinks_with_gain_and_stays_below_exact_margin(zeta):
    prev = math.inf
    for w in (2.0, 5.0, 10.0, 20.0):
        k1, k2 = [[w * w]], [[2 * zeta * w]]
        r = theorem1_h_max(k1, k2, starts=1)
        exact = exact_delay_margin(k1, k2)
        assert 0.0 < r.h_max_s < exact
        assert r.h_max_s < prev
        prev = r.h_max_s
        assert check_certificate1(k1, k2, r.h_max_s, r.certificate) > 0.0


# ----------------------------------------------------------------------------- Theorem 2
def test_kernel_integral_exact_and_matches_moments():
    for lam in (2, 3, 4):
        c, p = omega_poly(1, lam)
        vs = 0.05
        # Lemma 1: ∫Ω_1(ψ) ψ^m dψ = δ_m1 for m <= Λ
        for m in range(lam + 1):
            mom = vs * c / vs**2 * float((p * np.polynomial.Polynomial([0.0, -vs]) ** m).integ()(1.0))
            assert mom == pytest.approx(1.0 if m == 1 else 0.0, abs=1e-9)
        psi = np.linspace(-vs, 0.0, 200001)
        om = c / vs**2 * p(-psi / vs)
        assert ad2_integral(lam, vs) == pytest.approx(np.trapezoid(om**2, psi), rel=1e-6)
    assert kbar_of(2, 0.03) == pytest.approx(192.0 / 0.03**2, rel=1e-12)
    assert kbar_of(2, math.inf) == 0.0


def test_theorem2_infeasible_with_reason():
    # the numerical search, run although the proof already says no: it agrees
    r = theorem2_h_max([[25.0]], [[10.0]], 2, 0.03, starts=1, max_evals=400, search_when_obstructed=True)
    assert r.h_max_s == 0.0 and r.certificate is None and r.lambda_min is None
    assert "infeasible" in r.reason and "A + B̆" in r.reason
    assert r.best_necessary_margin is not None and r.best_necessary_margin <= 0.0
    # even the F̄ -> 0 limit (ς -> inf) admits nothing
    assert theorem2_h_max([[25.0]], [[10.0]], 2, math.inf, starts=1, max_evals=400, search_when_obstructed=True).h_max_s == 0.0
    # by default the proof short-cuts the search
    fast = theorem2_h_max([[25.0]], [[10.0]], 2, 0.03)
    assert fast.h_max_s == 0.0 and fast.starts == 0 and "A + B̆" in (fast.reason or "")
    assert theorem2_admissible([[25.0]], [[10.0]], 2, 0.03, 1e-4, starts=1, max_evals=300) == (False, None)
    vs, margin = theorem2_best_varsigma([[25.0]], [[10.0]], 2, 1e-3, starts=1, max_evals=300)
    assert vs == math.inf and margin == -1.0


def test_theorem2_obstruction_on_random_certificates():
    """Θ has a non-positive eigenvalue for any certificate; builder and checker agree."""
    rng = np.random.default_rng(3)
    k1, k2 = np.diag([25.0, 9.0]), np.diag([10.0, 4.0])
    a_brv = np.block([[0 * I2, I2], [-k1, -k2 + k2]])
    assert np.trace(a_brv) == 0.0
    for _ in range(20):
        mats = []
        for _ in range(3):
            x = rng.normal(size=(4, 4))
            mats.append(x @ x.T + 0.1 * np.eye(4))
        q, d, l_ = mats
        beta, xi, h, vs = 10 ** rng.uniform(-3, 1), 1 + 10 ** rng.uniform(-3, 7), 10 ** rng.uniform(-4, -1), 10 ** rng.uniform(-2, 1)
        cert = Certificate2(Q=q, D=d, L=l_, beta=beta, xi=xi, P=np.eye(4))
        lm_check = check_certificate2(k1, k2, 2, vs, h, cert)
        lm_build = float(np.linalg.eigvalsh(theta_matrix(k1, k2, kbar_of(2, vs), h, cert))[0])
        assert lm_check <= 0.0
        assert lm_check == pytest.approx(lm_build, rel=1e-6, abs=1e-9 * np.abs(lm_build) + 1e-9)


# ----------------------------------------------------------------------------- exact margin
def _pade_max_real(k1: float, k2: float, h: float, order: int = 10) -> float:
    """Max real part of the roots of s² den(s) + (k2 s + k1) num(s), [N/N] Padé of e^{-sh}."""
    ks = np.arange(order + 1)
    c = np.array([factorial(2 * order - k) * factorial(order) / (factorial(2 * order) * factorial(k) * factorial(order - k)) for k in ks])
    num = np.polynomial.Polynomial(c * (-h) ** ks)
    den = np.polynomial.Polynomial(c * h**ks)
    char = np.polynomial.Polynomial([0, 0, 1]) * den + np.polynomial.Polynomial([k1, k2]) * num
    roots = char.roots()
    w = math.sqrt(0.5 * (k2 * k2 + math.sqrt(k2**4 + 4 * k1 * k1)))
    near = roots[np.abs(roots) < 3.0 * w]  # Padé is accurate there; far roots are artefacts
    return float(np.max(near.real))


def _dde_growth(k1: float, k2: float, h: float, t_end: float) -> float:
    """Simulate ë = -k2 ė(t-h) - k1 e(t-h) (constant history e = 1); ratio of late to early peak."""
    steps_h = 200
    dt = h / steps_h
    n = int(t_end / dt)
    e = np.ones(n + steps_h + 1)
    v = np.zeros(n + steps_h + 1)
    for i in range(steps_h, n + steps_h):
        j = i - steps_h
        v[i + 1] = v[i] + dt * (-k2 * v[j] - k1 * e[j])
        e[i + 1] = e[i] + dt * v[i + 1]
    half = (n + steps_h) // 2
    return float(np.max(np.abs(e[half:])) / np.max(np.abs(e[steps_h:half])))


@pytest.mark.parametrize("k1,k2", [(25.0, 10.0), (4.0, 2.8), (100.0, 5.0)])
def test_exact_delay_margin_independently(k1, k2):
    h = axis_delay_margin(k1, k2)
    w = math.sqrt(0.5 * (k2 * k2 + math.sqrt(k2**4 + 4 * k1 * k1)))
    s = 1j * w
    assert abs(s * s + (k2 * s + k1) * np.exp(-s * h)) < 1e-9 * (w * w)  # exact root on the axis at h*
    assert _pade_max_real(k1, k2, 0.97 * h) < 0.0 < _pade_max_real(k1, k2, 1.03 * h)
    t_end = 60.0 / w
    assert _dde_growth(k1, k2, 0.9 * h, t_end) < 1.0 < _dde_growth(k1, k2, 1.1 * h, t_end)


def test_exact_delay_margin_matrix_gains():
    rot = np.array([[math.cos(0.4), -math.sin(0.4)], [math.sin(0.4), math.cos(0.4)]])
    k1 = rot @ np.diag([25.0, 4.0]) @ rot.T
    k2 = rot @ np.diag([10.0, 2.8]) @ rot.T
    assert exact_delay_margin(k1, k2) == pytest.approx(min(axis_delay_margin(25, 10), axis_delay_margin(4, 2.8)), rel=1e-9)
    assert exact_delay_margin(25 * I2, 10 * I2) == pytest.approx(axis_delay_margin(25, 10))
    with pytest.raises(ConfigError, match="commute"):
        exact_delay_margin(np.array([[25.0, 5.0], [5.0, 16.0]]), np.diag([10.0, 6.0]))


# ----------------------------------------------------------------------------- validation
@pytest.mark.parametrize(
    "k1,k2,match",
    [
        (-25.0 * I2, 10.0 * I2, "k1=.*positive definite"),
        (25.0 * I2, np.diag([10.0, -1.0]), "k2=.*positive definite"),
        (np.array([[25.0, 1.0], [0.0, 25.0]]), 10.0 * I2, "k1=.*symmetric"),
        (np.ones((2, 3)), 10.0 * I2, "k1=.*square"),
        (25.0 * I2, 10.0 * np.eye(3), "k1,k2=.*same shape"),
        (np.array([25.0, 25.0]), 10.0 * I2, "k1=.*square"),
    ],
)
def test_invalid_gains_raise_config_error(k1, k2, match):
    with pytest.raises(ConfigError, match=match):
        validate_gains(k1, k2)
    with pytest.raises(ConfigError, match=match):
        theorem1_h_max(k1, k2, starts=1)


def test_hurwitz_rule_names_the_value():
    # symmetric PD K1, K2 always give a Hurwitz A; the rule itself (used by validate_gains) is checked here
    with pytest.raises(ConfigError, match=r"k1,k2=.*Hurwitz"):
        require_hurwitz(np.array([[0.0, 1.0], [1.0, -1.0]]), "k1,k2")


# ----------------------------------------------------------------------------- glue
def test_bisection_driver_on_synthetic_predicate():
    true = 0.01234
    calls = []

    def stable(h: float) -> bool:
        calls.append(h)
        return h < true

    h = empirical_margin_bisect(stable, 1e-4, 1.0, 1e-6)
    assert true - 1e-6 <= h < true
    assert all(1e-4 <= c <= 1.0 for c in calls)
    assert empirical_margin_bisect(lambda h: False, 1e-4, 1.0, 1e-6) == 0.0
    assert empirical_margin_bisect(lambda h: True, 1e-4, 1.0, 1e-6) == 1.0
    with pytest.raises(ConfigError):
        empirical_margin_bisect(stable, 1.0, 0.5, 1e-6)


def test_theory_report_shape_and_format():
    def fake_empirical(k1, k2, law):
        assert k1.shape == (2, 2)
        return {"tdc": 0.11, "ftdc": 0.09, "tarc": 0.1}[law]

    rep = theory_report(25.0, 10.0, n=2, lam=2, varsigma=0.03, empirical=True, empirical_fn=fake_empirical, starts=1)
    assert set(rep) == {"gains", "theorem1", "theorem2", "exact_delay_margin_s", "empirical_margin_s"}
    assert rep["gains"]["k1"] == [[25.0, 0.0], [0.0, 25.0]]
    assert set(rep["theorem1"]) == {"h_max_s", "lambda_min", "certificate", "search"}
    assert set(rep["theorem1"]["certificate"]) == {"Q", "D", "beta", "xi", "P"}
    assert np.asarray(rep["theorem1"]["certificate"]["Q"]).shape == (4, 4)
    assert {"h_max_s", "lambda_min", "certificate"} <= set(rep["theorem2"])
    assert rep["theorem2"]["h_max_s"] == 0.0 and rep["theorem2"]["certificate"] is None
    assert rep["empirical_margin_s"] == {"tdc": 0.11, "ftdc": 0.09, "tarc": 0.1}
    assert rep["exact_delay_margin_s"] == pytest.approx(axis_delay_margin(25, 10))
    json.loads(json.dumps(rep))
    text = format_theory_report(rep)
    assert "with these gains the sampling interval must not exceed" in text
    assert f"{rep['theorem1']['h_max_s']:.4g} s (Theorem 1)" in text
    no_emp = theory_report(25.0, 10.0, starts=1)
    assert no_emp["empirical_margin_s"] is None


def test_theory_sweep_and_markdown():
    rows = theory_sweep([3.0, 6.0], 0.8, 2, 0.03, empirical_fn=lambda k1, k2, law: 0.05, laws=("tdc",), starts=1)
    assert [r["omega"] for r in rows] == [3.0, 6.0]
    assert rows[0]["k1"] == 9.0 and rows[0]["k2"] == pytest.approx(4.8)
    assert rows[1]["theorem1_h_max_s"] < rows[0]["theorem1_h_max_s"]
    for r in rows:
        assert r["exact_over_theorem1"] > 1.0
        assert r["exact_over_theorem2"] is None
        assert r["empirical_over_theorem1"]["tdc"] == pytest.approx(0.05 / r["theorem1_h_max_s"])
    json.loads(json.dumps(rows))
    md = format_sweep_markdown(rows)
    table, note = md.split("\n\n")
    assert table.count("\n") == 3 and "continuous/Thm 1" in table and "empirical tdc (s)" in table
    assert "exact" not in table and "not of the sampled loop" in note


def test_load_gain_file(tmp_path):
    j = tmp_path / "g.json"
    j.write_text(json.dumps({"k1": [[25, 1], [1, 16]], "k2": [10, 8]}))
    k1, k2 = load_gain_file(j)
    assert k1.tolist() == [[25, 1], [1, 16]] and k2.tolist() == [[10, 0], [0, 8]]
    t = tmp_path / "g.toml"
    t.write_text("[gains]\nk1 = 25.0\nk2 = 10.0\n")
    k1, k2 = load_gain_file(t, n=3)
    assert k1.shape == (3, 3) and k2[2, 2] == 10.0
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"k1": -1.0, "k2": 10.0}))
    with pytest.raises(ConfigError, match="k1"):
        load_gain_file(bad)
    with pytest.raises(ConfigError, match="gain_file"):
        load_gain_file(tmp_path / "missing.json")


def test_a_cholesky_failure_inside_theorem_2s_inner_search_is_the_boundary_not_an_exception(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Where eigvalsh calls r = I − τX − Y/τ positive definite by a rounding error's margin,
    Cholesky refuses it (seen in the 'B̄ and B̆ swapped' reading at ς = ∞): that τ is the boundary."""
    import dataclasses

    import controller.theory.theorem2 as t2
    from controller.theory.kernel import kbar_of

    prob = t2._T2Problem(np.array([[25.0]]), np.array([[10.0]]), "axis", kbar_of(2, math.inf))
    prob.s = dataclasses.replace(prob.s, bbrv=0.0 * prob.s.bbrv)  # the 'PB̆ coupling dropped' reading
    # a feasible point of that reading (its search from one start, 200 evaluations)
    x = np.array([0.36023314511996546, -0.04464857069484066, 0.013495413876291194, -1.079993266833405,
                  0.3278991057612963, -0.0025964826226567684, 0.007072995012198476, -0.001209873431649685])
    args = prob.unpack(x)
    assert t2._t2_inner(prob.s, *args, prob.kbar)[0] > 0.0  # feasible: the inner search factors r
    real, calls = t2.inv_chol, []

    def refusing(m: np.ndarray) -> np.ndarray:
        calls.append(m)
        if len(calls) == 1:  # Q's factor; every later one is an r of the inner search
            return real(m)
        raise np.linalg.LinAlgError("Matrix is not positive definite")

    monkeypatch.setattr(t2, "inv_chol", refusing)
    h2, beta, _, _ = t2._t2_inner(prob.s, *args, prob.kbar)
    assert len(calls) > 1 and h2 == 0.0 and math.isnan(beta)
