"""The machinery behind VF-P and CVF-P: the modules of lfdbench.methods.polyfield."""

from __future__ import annotations

from math import comb

import numpy as np
import pytest

from lfdbench import Demonstration
from lfdbench.methods.polyfield import sos
from lfdbench.methods.polyfield.basis import MonomialBasis
from lfdbench.methods.polyfield.certificate import _sampled_K, check_interval_certificate
from lfdbench.methods.polyfield.field import PolynomialField
from lfdbench.methods.polyfield.loss import QuadraticLoss
from lfdbench.methods.polyfield.paths import fit_demo_path


# -- monomials and fields ----------------------------------------------------------------------
@pytest.mark.parametrize("n_dims, degree", [(1, 4), (2, 5), (3, 3), (7, 3)])
def test_monomial_count_and_values(n_dims, degree):
    basis = MonomialBasis.of_degree(n_dims, degree)
    assert basis.n_terms == comb(n_dims + degree, degree)
    assert len({tuple(e) for e in basis.exponents}) == basis.n_terms
    X = np.random.default_rng(0).standard_normal((11, n_dims))
    direct = np.prod(X[:, None, :] ** basis.exponents[None], axis=2)
    np.testing.assert_allclose(basis.evaluate(X), direct, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("include_constant", [True, False])
def test_basis_and_field_jacobians_match_finite_differences(include_constant):
    rng = np.random.default_rng(1)
    basis = MonomialBasis.of_degree(3, 4, include_constant)
    X = rng.standard_normal((9, 3))
    h = 1e-6
    fd = np.stack([(basis.evaluate(X + h * e) - basis.evaluate(X - h * e)) / (2 * h)
                   for e in np.eye(3)], axis=2)
    np.testing.assert_allclose(basis.jacobian(X), fd, atol=1e-6)
    field = PolynomialField(basis.exponents, rng.standard_normal((basis.n_terms, 3)), 2.5)
    fd = np.stack([(field(X + h * e) - field(X - h * e)) / (2 * h) for e in np.eye(3)], axis=2)
    np.testing.assert_allclose(field.jacobian(X), fd, atol=1e-5)


def test_field_scaling_is_undone_and_jacobian_invariant():
    """f(x) = L g(x / L): velocities scale with L, the Jacobian J_f(L y) = J_g(y) does not."""
    rng = np.random.default_rng(2)
    basis = MonomialBasis.of_degree(2, 3, include_constant=False)
    C = rng.standard_normal((basis.n_terms, 2))
    Y = rng.standard_normal((5, 2))
    g = PolynomialField(basis.exponents, C, 1.0)
    f = PolynomialField(basis.exponents, C, 40.0)
    np.testing.assert_allclose(f(40.0 * Y), 40.0 * g(Y), rtol=1e-12)
    np.testing.assert_allclose(f.jacobian(40.0 * Y), g.jacobian(Y), rtol=1e-12)


def test_gradient_bound_is_an_upper_bound():
    rng = np.random.default_rng(3)
    basis = MonomialBasis.of_degree(2, 4, include_constant=False)
    field = PolynomialField(basis.exponents, rng.standard_normal((basis.n_terms, 2)), 3.0)
    radius = np.array([2.0, 5.0])
    K = field.sym_jacobian_gradient_bound(radius, np.eye(2))
    X = rng.uniform(-radius, radius, size=(3000, 2))
    assert 0 < _sampled_K(field, X, np.eye(2)) <= K


# -- paths and loss ----------------------------------------------------------------------------
def _cubic_demo():
    t = np.linspace(0.0, 2.0, 301)
    x = np.stack([t ** 3 - 2 * t, 0.5 * t ** 2 + 1.0], axis=1)
    xdot = np.stack([3 * t ** 2 - 2, t], axis=1)
    return Demonstration(t, x, xdot, name="cubic")


def test_path_reproduces_a_polynomial_exactly():
    demo = _cubic_demo()
    path, info = fit_demo_path(demo, degree=3, n_pieces=4, tol=1.0)
    assert path.n_pieces == 4 and info["max_error"] < 1e-10
    np.testing.assert_allclose(path.evaluate(demo.t, derivative=True), demo.xdot, atol=1e-8)
    x, xdot = path.local(np.array([-1.0, 0.3, 1.0]))
    assert x.shape == xdot.shape == (4, 3, 2)


def test_adaptive_pieces_meet_the_tolerance():
    t = np.linspace(0.0, 3.0, 1000)
    x = np.stack([np.sin(3 * t), np.cos(2 * t)], axis=1)
    demo = Demonstration(t, x, np.stack([3 * np.cos(3 * t), -2 * np.sin(2 * t)], 1))
    coarse, info_c = fit_demo_path(demo, degree=1, n_pieces=None, tol=0.05)
    fine, info_f = fit_demo_path(demo, degree=1, n_pieces=None, tol=0.005)
    assert info_c["tolerance_met"] and info_f["tolerance_met"]
    assert info_f["max_error"] <= 0.005 and info_c["max_error"] <= 0.05
    assert fine.n_pieces > coarse.n_pieces > 1


def test_loss_quadrature_is_exact():
    """Doubling the Gauss-Legendre nodes changes nothing, and a fine Riemann sum agrees."""
    demo = _cubic_demo()
    path, _ = fit_demo_path(demo, degree=3, n_pieces=3, tol=1.0)
    basis = MonomialBasis.of_degree(2, 4)
    C = np.random.default_rng(4).standard_normal((basis.n_terms, 2))
    exact = QuadraticLoss.from_paths(basis, [path])
    assert exact.n_nodes == 4 * 3 + 1
    doubled = QuadraticLoss.from_paths(basis, [path], n_nodes=2 * exact.n_nodes)
    assert exact.value(C) == pytest.approx(doubled.value(C), rel=1e-11)
    t = np.linspace(0.0, 2.0, 200001)
    r = basis.evaluate(path.evaluate(t)) @ C - path.evaluate(t, derivative=True)
    riemann = np.trapezoid(np.sum(r ** 2, axis=1), t)
    assert exact.value(C) == pytest.approx(riemann, rel=1e-6)  # trapezoid error O(h^2)


def test_least_squares_and_conic_objective_agree():
    demo = _cubic_demo()
    path, _ = fit_demo_path(demo, degree=3, n_pieces=2, tol=1.0)
    basis = MonomialBasis.of_degree(2, 2)
    loss = QuadraticLoss.from_paths(basis, [path])
    C, _ = loss.least_squares()
    P, q, const = loss.conic_objective()
    x = C.ravel()
    assert 0.5 * x @ P @ x + q @ x + const == pytest.approx(loss.value(C) / loss.duration,
                                                            rel=1e-9, abs=1e-12)
    np.testing.assert_allclose(P @ x + q, 0.0, atol=1e-8)  # stationary point of the QP


# -- SOS on an interval ------------------------------------------------------------------------
@pytest.mark.parametrize("triangle", ["upper", "lower"])
def test_svec_round_trip(triangle):
    A = np.random.default_rng(5).standard_normal((5, 5))
    Q = A + A.T
    g = sos.matrix_to_svec(Q, triangle)
    np.testing.assert_allclose(sos.svec_to_matrix(g, 5, triangle), Q)
    assert g @ g == pytest.approx(np.sum(Q * Q))  # svec preserves the Frobenius inner product


@pytest.mark.parametrize("degree", [0, 1, 2, 5, 6])
@pytest.mark.parametrize("triangle", ["upper", "lower"])
def test_gram_maps_match_evaluation(degree, triangle):
    n = 2
    form = sos.interval_sos_form(degree, n)
    assert form.kind == ("even" if degree % 2 == 0 else "odd")
    rng = np.random.default_rng(degree)
    grams = []
    for k in form.block_sizes:
        A = rng.standard_normal((k, k))
        grams.append(A @ A.T)
    values = form.evaluate(grams, form.nodes)  # (nodes, n, n)
    a, b = sos.vech_pairs(n)
    mapped = sum(G @ sos.matrix_to_svec(Q, triangle)
                 for G, Q in zip(form.gram_maps(triangle), grams))
    np.testing.assert_allclose(mapped, values[:, a, b].ravel(), rtol=1e-10, atol=1e-10)


def _feasibility(pmat, degree, n, solver="CLARABEL"):
    """Is the fixed matrix polynomial ``pmat(u)`` SOS on [-1, 1] (no coefficients)?"""
    form = sos.interval_sos_form(degree, n)
    a, b = sos.vech_pairs(n)
    offset = pmat(form.nodes)[:, a, b].reshape(1, -1)
    program = sos.build_program(np.zeros((0, 0)), np.zeros(0), np.zeros((1, offset.shape[1], 0)),
                                offset, form, triangle=sos.SVEC_TRIANGLE[solver])
    return form, program, sos.solve_program(program, solver)


def test_dette_studden_accepts_psd_on_the_interval_only():
    """diag(1 - u^2, 1 + u) is PSD on [-1, 1] but not on R: certified; u I is not PSD: rejected."""
    def good(u):
        return np.stack([np.diag([1 - v * v, 1 + v]) for v in u])

    form, program, result = _feasibility(good, 2, 2)
    assert result.status == "optimal"
    grams = sos.unpack_grams(program, result.x)
    check = check_interval_certificate(form, [grams], lambda u: good(u)[None])
    assert check["identity_residual_max"] < 1e-6 and check["gram_min_eig"] > -1e-7
    assert min(check["lambda_min_lower_bound"]) > -1e-6
    _, _, bad = _feasibility(lambda u: np.stack([v * np.eye(2) for v in u]), 1, 2)
    assert bad.status == "infeasible"


def test_certificate_check_catches_a_wrong_identity():
    def good(u):
        return np.stack([np.diag([1 - v * v, 1 + v]) for v in u])

    form, program, result = _feasibility(good, 2, 2)
    grams = sos.unpack_grams(program, result.x)
    shifted = check_interval_certificate(form, [grams], lambda u: good(u)[None] - 0.1)
    assert shifted["identity_residual_max"] > 0.05
    assert min(shifted["lambda_min_lower_bound"]) < -0.05


def test_unknown_solver_is_one_config_error():
    from lfdbench.errors import ConfigError

    with pytest.raises(ConfigError, match="installed: .*CLARABEL"):
        sos.resolve_solver("NO_SUCH_SOLVER")
    with pytest.raises(ConfigError, match="formulation"):
        sos.resolve_solver("CLARABEL", "sparse")


def test_direct_status_words_are_cvxpys():
    from cvxpy.reductions.solvers.conic_solvers.clarabel_conif import CLARABEL
    from cvxpy.reductions.solvers.conic_solvers.scs_conif import SCS

    assert sos.CLARABEL_STATUS == CLARABEL.STATUS_MAP
    assert sos.SCS_STATUS == SCS.STATUS_MAP
