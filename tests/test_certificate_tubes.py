"""CVF-P certificate internals pinned by hand-derived values (issue #20, mutation testing).

- :func:`check_interval_certificate`: the identity residual ``max_u |eig(P(u) - SOS(u))|``
  over the end points and ``n_check`` Chebyshev points of the first kind
  ``cos(pi (k + 1/2) / n_check)`` (default ``8 (D + 1)``), the Gram eigenvalues and the
  lower bound ``sum_b min(0, lambda_min Q_b) max_u w_b (m_b + 1) - residual``;
- the empirical tube: the last radius ``TUBE_RADII * extent`` before the first one where
  ``lambda_max(sym(M J) + rate M) > 0`` at ``centre + r v`` for some direction ``v``;
- the tube of the paper's Proposition 1: ``epsilon = rate lambda_min(M) / (2 n K)``, with
  ``K = max_ij sup ||grad sym(M J)_ij||`` on the box grown by the margin ``r`` and the radius
  ``max_r min(epsilon(r), r)``.

The fields are chosen so that every quantity has a closed form: ``f = (-x1 - q x1^p, -x2)``
has ``sym(M J)_11 = M_11 (-1 - p q x1^(p-1))`` and every other entry of ``sym(M J)`` constant.
"""

from __future__ import annotations

import numpy as np
import pytest
from _polyfield_imports import PolynomialField, certificate_module, check_interval_certificate
from _polyfield_imports import interval_sos_form

TUBE_RADII = np.geomspace(1e-3, 1.0, 31)  # the grid the certificate documents


def _field(q=0.0, power=2, n=2):
    """``f(x) = -x + (-q x1^power) e1`` as a PolynomialField (exponent rows, C = coef)."""
    exponents = [list(row) for row in np.eye(n, dtype=int)]
    coef = [list(row) for row in -np.eye(n)]
    if q:
        exponents.append([power] + [0] * (n - 1))
        coef.append([-q] + [0.0] * (n - 1))
    return PolynomialField(np.array(exponents, dtype=int), np.array(coef, float), 1.0)


# -- the interval SOS check --------------------------------------------------------------------
def test_interval_check_residual_sampled_eigenvalues_and_bound_on_two_pieces():
    """Degree-0 form: one block, multiplier 1, so SOS(u) = Q. With Q = diag(0.5, 10) and
    P_0(u) = diag(0.5 + (u - 0.7)^2, 10), P_1(u) = diag(0.5 + 2 (u + 0.7)^2, 10), n_check = 2:
    u = (-1, 1, cos(pi/4), cos(3 pi/4)). Residual P - Q = diag(g, 0): piece 0 max (1.7)^2 = 2.89
    at u = -1, piece 1 2 (1.7)^2 = 5.78 at u = 1. Sampled lambda_min: 0.5 + d^2 and 0.5 + 2 d^2,
    d = 1/sqrt(2) - 0.7 (the interior nodes nearest 0.7 and -0.7). Bound: min(0.5, 0) - residual."""
    form = interval_sos_form(0, 2)
    Q = np.diag([0.5, 10.0])

    def pmat_at(u):
        g = np.stack([(u - 0.7) ** 2, 2.0 * (u + 0.7) ** 2])  # (pieces, len(u))
        P = np.zeros((2, len(u), 2, 2))
        P[:, :, 0, 0] = 0.5 + g
        P[:, :, 1, 1] = 10.0
        return P

    out = check_interval_certificate(form, [[Q], [Q]], pmat_at, n_check=2)
    d = 1.0 / np.sqrt(2.0) - 0.7
    assert out["n_check_points"] == 4
    assert out["identity_residual_max"] == pytest.approx(5.78, abs=1e-12)
    assert out["identity_residual_rel"] == pytest.approx(5.78 / 10.0, abs=1e-12)  # over max |P|
    assert out["gram_min_eig"] == pytest.approx(0.5, abs=1e-12)
    assert out["lambda_min_lower_bound"] == pytest.approx([-2.89, -5.78], abs=1e-12)
    assert out["lambda_min_sampled"] == pytest.approx([0.5 + d * d, 0.5 + 2 * d * d], abs=1e-12)


def test_interval_check_of_a_zero_matrix_divides_the_residual_by_one():
    """P = 0, Q = diag(0.5, 0): residual |eig(-Q)| max = 0.5; max |P| = 0, so rel = 0.5 / 1."""
    form = interval_sos_form(0, 2)
    out = check_interval_certificate(form, [[np.diag([0.5, 0.0])]],
                                     lambda u: np.zeros((1, len(u), 2, 2)), n_check=3)
    assert out["identity_residual_max"] == pytest.approx(0.5, abs=1e-15)
    assert out["identity_residual_rel"] == pytest.approx(0.5, abs=1e-15)
    assert out["gram_min_eig"] == pytest.approx(0.0, abs=1e-15)
    assert out["lambda_min_lower_bound"] == pytest.approx([-0.5], abs=1e-15)


def test_interval_check_needs_one_gram_set_per_piece():
    form = interval_sos_form(0, 2)
    with pytest.raises(ValueError, match="3 Gram sets for 2 pieces"):
        check_interval_certificate(form, [[np.eye(2)]] * 3, lambda u: np.zeros((2, len(u), 2, 2)))


@pytest.mark.parametrize("degree, weights, n_points", [
    # even D = 2: blocks of degree (1, 0), multipliers 1 and 1 - u^2 (max 1): weights (2, 1)
    (2, (2.0, 1.0), 8 * 3 + 2),
    # odd D = 1: blocks of degree (0, 0), multipliers 1 + u and 1 - u (max 2): weights (2, 2)
    (1, (2.0, 2.0), 8 * 2 + 2),
])
def test_interval_check_bound_weights_and_default_points(degree, weights, n_points):
    """An exact identity (P = SOS of the Gram matrices, residual ~ 0) with Q_0 = -0.1 I and
    Q_1 = -0.3 I: the bound is -0.1 w_0 - 0.3 w_1 with w_b = max_u multiplier_b (m_b + 1)."""
    n = 2
    form = interval_sos_form(degree, n)
    grams = [-0.1 * np.eye(form.block_sizes[0]), -0.3 * np.eye(form.block_sizes[1])]
    out = check_interval_certificate(form, [grams], lambda u: form.evaluate(grams, u)[None])
    assert out["n_check_points"] == n_points
    assert out["identity_residual_max"] < 1e-12
    assert out["gram_min_eig"] == pytest.approx(-0.3, abs=1e-12)
    assert out["lambda_min_lower_bound"][0] == pytest.approx(-0.1 * weights[0] - 0.3 * weights[1],
                                                             abs=1e-12)


# -- the empirical tube --------------------------------------------------------------------------
def _threshold_field(threshold, rate):
    """f = (-x1 - q x1^2, -x2, ...) with M = I: lambda_max(sym(J) + rate I) =
    max(-1 - 2 q x1, -1) + rate > 0 exactly where x1 < -(1 - rate) / (2 q) = -threshold."""
    return (1.0 - rate) / (2.0 * threshold)


@pytest.mark.parametrize("n, n_directions", [(2, 16), (3, 12)])
def test_empirical_tube_ends_before_the_first_violating_radius(n, n_directions):
    """Radii 2 TUBE_RADII (extent 2): the first above the threshold 0.63 is 2 * 10^-0.5 =
    0.632, so the tube is the one before, 2 * 10^-0.6. Only the direction -e1 reaches
    x1 = -0.632 there (2-D: the 16 angles k pi / 8 include pi; n-D: the axes +-e_i and 2n
    random directions); the next best 2-D direction (cos 7 pi / 8) only reaches -0.584."""
    rate, extent = 0.5, 2.0
    field = _field(q=_threshold_field(0.63, rate), n=n)
    out = certificate_module.empirical_tube_radius(field, np.zeros((1, n)), np.eye(n), rate,
                                                   extent)
    assert out["radius"] == pytest.approx(2.0 * 10 ** -0.6, rel=1e-12)
    assert out["first_violation_radius"] == pytest.approx(2.0 * 10 ** -0.5, rel=1e-12)
    assert out["capped"] is False
    assert out["rate"] == rate
    assert out["n_centres"] == 1 and out["n_radii"] == len(TUBE_RADII)
    assert out["n_directions"] == n_directions


def test_empirical_tube_of_a_contracting_field_is_capped_and_a_violated_centre_has_none():
    """f = -x contracts at any rate < 1 everywhere: the tube is the largest radius, extent.
    At rate 2, sym(J) + 2 I = I > 0 at the centre itself: radius 0, violated at the first."""
    centres = np.array([[0.0, 0.0], [3.0, -1.0]])
    ok = certificate_module.empirical_tube_radius(_field(), centres, np.eye(2), 0.5, 4.0)
    assert ok["radius"] == pytest.approx(4.0) and ok["first_violation_radius"] is None
    assert ok["capped"] is True and ok["n_centres"] == 2
    bad = certificate_module.empirical_tube_radius(_field(), centres, np.eye(2), 2.0, 4.0)
    assert bad["radius"] == 0.0
    assert bad["first_violation_radius"] == pytest.approx(4.0 * 1e-3)
    assert bad["capped"] is False


# -- Proposition 1 ----------------------------------------------------------------------------------
METRIC = np.diag([1.0, 0.25])  # lambda_min(M) = c = 0.25


def test_proposition1_of_a_linear_field_is_capped_by_the_largest_margin():
    """Constant Jacobian: K = 0, epsilon = inf, so max_r min(inf, r) = the largest margin."""
    points = np.array([[0.0, 0.0], [1.0, 1.0]])
    out = certificate_module.proposition1_radius(_field(), points, METRIC, 1.0, 2.0)
    assert out["epsilon"] == pytest.approx(2.0) and out["box_margin"] == pytest.approx(2.0)
    assert out["K_bound"] == 0.0 and out["capped"] is True
    assert out["c"] == pytest.approx(0.25) and out["rate"] == 1.0
    assert out["epsilon_sampled_K"] is None  # a sampled K of 0 gives no finite radius


def test_proposition1_of_a_quadratic_field():
    """f1 = -x1 - x1^2: grad sym(M J)_11 = (-2 M_11, 0), every other entry constant, so K = 2
    (bound and samples alike). epsilon = rate c / (2 n K) = 1 * 0.25 / (2 * 2 * 2) = 1/32; the
    first margin reaching it is 10^-1.5 (TUBE_RADII, extent 1)."""
    points = np.array([[0.0, 0.0], [1.0, 0.5]])
    out = certificate_module.proposition1_radius(_field(q=1.0), points, METRIC, 1.0, 1.0)
    assert out["K_bound"] == pytest.approx(2.0, rel=1e-12)
    assert out["epsilon"] == pytest.approx(1.0 / 32.0, rel=1e-12)
    assert out["box_margin"] == pytest.approx(10 ** -1.5, rel=1e-12)
    assert out["capped"] is False and out["c"] == pytest.approx(0.25)
    assert out["epsilon_sampled_K"] == pytest.approx(1.0 / 32.0, rel=1e-6)  # central differences


def test_proposition1_of_a_cubic_field_grows_K_with_the_box():
    """f1 = -x1 - q x1^3: grad sym(M J)_11 = (-6 q M_11 x1, 0), so on the box grown by r around
    points with x1 in [-0.2, 0.5], K(r) = 6 q (0.5 + r) and epsilon(r) = rate c / (2 n K(r)).
    The radius is max over the margins r of min(epsilon(r), r) (Proposition 1 on Omega)."""
    q, rate, extent = 2.0, 1.0, 1.0
    points = np.array([[-0.2, 0.0], [0.5, 0.1], [0.1, -0.3]])
    out = certificate_module.proposition1_radius(_field(q=q, power=3), points, METRIC, rate,
                                                 extent)
    margins = TUBE_RADII * extent
    K = 6.0 * q * (0.5 + margins)
    eps = rate * 0.25 / (2 * 2 * K)
    best = int(np.argmax(np.minimum(eps, margins)))
    assert out["epsilon"] == pytest.approx(min(eps[best], margins[best]), rel=1e-12)
    assert out["box_margin"] == pytest.approx(margins[best], rel=1e-12)
    assert out["K_bound"] == pytest.approx(K[best], rel=1e-12)
    # the sampled K is the largest |6 q x1| over 2000 uniform points of the box: below the bound
    sampled_K = rate * 0.25 / (2 * 2 * out["epsilon_sampled_K"])
    assert 0.9 * K[best] < sampled_K <= K[best] * (1 + 1e-6)


# -- contraction_certificate: what it reports, on a path and samples with known rates ----------
def _path_and_demos():
    """One straight path piece from (0, 0.2) to (-0.4, 0.4) (x1 in [-0.4, 0]) and one
    demonstration with x1 in {-0.3, -0.1, 0}, whose largest |coordinate| (the extent) is 0.5."""
    from _polyfield_imports import certificate_module as cm

    path = cm.PiecewisePolynomialPath(np.array([0.0, 1.0]),
                                      np.array([[[-0.2, 0.3], [-0.2, 0.1]]]))
    x = np.array([[-0.3, 0.5], [-0.1, 0.2], [0.0, 0.0]])
    demo = cm.Demonstration(np.array([0.0, 1.0, 2.0]), x, np.zeros_like(x), name="d")
    return path, demo


def test_contraction_certificate_reports_rates_eigenvalues_and_tubes():
    """f = (-x1 - x1^2, -x2), M = diag(1, 0.25): sym(M J) = diag(-1 - 2 x1, -0.25), so the rate
    (largest r with -sym(M J) >= r M) is min(1 + 2 x1, 1): 0.2 on the path (x1 = -0.4), 0.4 on
    the samples (x1 = -0.3). lambda_max(sym(M J) + tau M) at tau = 0.3: path max(0.1, -0.175),
    samples max(-0.1, -0.175); at tau / 2: samples max(-0.25, -0.2125). The tubes use the rate
    tau (no SOS check), the empirical one tau / 2, both the extent max |x| = 0.5."""
    path, demo = _path_and_demos()
    field, tau = _field(q=1.0), 0.3
    out = certificate_module.contraction_certificate(field, [path], [demo], METRIC, tau,
                                                     required=False)
    assert out["applicable"] is False and out["verified"] is None and out["tau"] == tau
    assert out["metric_min_eig"] == pytest.approx(0.25)
    assert out["min_rate_path"] == pytest.approx(0.2, abs=1e-12)
    assert out["min_rate_samples"] == pytest.approx(0.4, abs=1e-12)
    assert out["contracting_along_paths"] is True and out["contracting_along_samples"] is True
    assert out["max_eig_path"] == pytest.approx(0.1, abs=1e-12)
    assert out["max_eig_samples"] == pytest.approx(-0.1, abs=1e-12)
    assert out["max_eig_samples_half_tau"] == pytest.approx(-0.2125, abs=1e-12)
    assert out["n_path_points"] == len(path.dense()) and out["n_sample_points"] == 3
    assert "sos" not in out and "certified_rate" not in out
    centres = path.dense(100)  # TUBE_POINTS_PER_PATH points on its one piece
    assert out["tube_proposition1"] == certificate_module.proposition1_radius(
        field, path.dense(), METRIC, tau, 0.5)
    assert out["tube_empirical"] == certificate_module.empirical_tube_radius(
        field, centres, METRIC, tau / 2, 0.5)


def test_contraction_certificate_with_an_sos_check_uses_the_certified_rate():
    """certified = sos_tau (default tau) + min(lower bound, 0) / lambda_min(M): with bounds
    (-0.01, 0.02) and c = 0.25, 0.35 - 0.04 = 0.31 (sos_tau 0.35) or 0.3 - 0.04 = 0.26; the
    tubes then use that rate. verified needs it AND max_eig_path <= 1e-3 tau (0.1 here: no)."""
    path, demo = _path_and_demos()
    field, tau = _field(q=1.0), 0.3
    check = {"lambda_min_lower_bound": [-0.01, 0.02]}
    out = certificate_module.contraction_certificate(field, [path], [demo], METRIC, tau,
                                                     required=True, sos_check=check, sos_tau=0.35)
    assert out["applicable"] is True and out["sos"] is check
    assert out["certified_rate"] == pytest.approx(0.31, abs=1e-12)
    assert out["verified"] is False
    assert out["tube_proposition1"] == certificate_module.proposition1_radius(
        field, path.dense(), METRIC, out["certified_rate"], 0.5)
    assert out["tube_empirical"] == certificate_module.empirical_tube_radius(
        field, path.dense(100), METRIC, out["certified_rate"] / 2, 0.5)
    default = certificate_module.contraction_certificate(field, [path], [demo], METRIC, tau,
                                                         required=True, sos_check=check)
    assert default["certified_rate"] == pytest.approx(0.26, abs=1e-12)


def test_contraction_certificate_at_rate_zero_and_on_the_edge_of_contraction():
    """A path reaching x1 = -0.5 has rate 1 + 2 x1 = 0 there: not contracting (rate > 0 is
    required). tau = 0 (VF-P): no Proposition 1 tube, the empirical one at rate 0. A certified
    rate <= 0 is treated the same way."""
    from _polyfield_imports import certificate_module as cm

    _, demo = _path_and_demos()
    edge = cm.PiecewisePolynomialPath(np.array([0.0, 1.0]), np.array([[[-0.25, 0.0], [-0.25, 0.0]]]))
    field = _field(q=1.0)
    out = certificate_module.contraction_certificate(field, [edge], [demo], METRIC, 0.0,
                                                     required=False)
    assert out["min_rate_path"] == pytest.approx(0.0, abs=1e-15)
    assert out["contracting_along_paths"] is False and out["contracting_along_samples"] is True
    assert out["tube_proposition1"] is None
    assert out["tube_empirical"] == certificate_module.empirical_tube_radius(
        field, edge.dense(100), METRIC, 0.0, 0.5)
    bad = certificate_module.contraction_certificate(
        field, [edge], [demo], METRIC, 0.3, required=True,
        sos_check={"lambda_min_lower_bound": [-0.1]})  # 0.3 - 0.1 / 0.25 = -0.1
    assert bad["certified_rate"] == pytest.approx(-0.1, abs=1e-12)
    assert bad["tube_proposition1"] is None and bad["verified"] is False


def test_contraction_certificate_of_samples_all_at_the_origin_uses_extent_one():
    """The tubes' radii scale with max |x| of the samples; samples all at 0 give extent 1."""
    from _polyfield_imports import certificate_module as cm

    path, _ = _path_and_demos()
    zeros = np.zeros((3, 2))
    demo = cm.Demonstration(np.array([0.0, 1.0, 2.0]), zeros, zeros, name="d")
    field = _field(q=1.0)
    out = certificate_module.contraction_certificate(field, [path], [demo], METRIC, 0.3,
                                                     required=False)
    assert out["tube_empirical"] == certificate_module.empirical_tube_radius(
        field, path.dense(100), METRIC, 0.15, 1.0)


def _sum_squared_field(q=1.0):
    """f = -x + q g^2 (1, 1, 1) with g = x1 + x2 + x3: J = -I + 2 q g 11^T, so
    lambda_max(sym J) = -1 + 6 q g for g > 0: at rate 0 a point violates iff g > 1 / (6 q)."""
    ex = [[1, 0, 0], [0, 1, 0], [0, 0, 1], [2, 0, 0], [0, 2, 0], [0, 0, 2],
          [1, 1, 0], [1, 0, 1], [0, 1, 1]]
    C = np.zeros((9, 3))
    C[:3] = -np.eye(3)
    C[3:6] = q
    C[6:] = 2 * q
    return PolynomialField(np.array(ex), C, 1.0)


def test_empirical_tube_in_3d_uses_unit_axis_and_seeded_random_directions():
    """n > 2: the directions are +-e_i and 2n standard-normal draws (numpy default_rng(seed))
    scaled to unit length. From the origin, centre + r v violates iff r (v1 + v2 + v3) > 1/6,
    so the first violating radius is the first grid radius with r max_v sum(v) > 1/6."""
    field = _sum_squared_field()
    for seed in (0, 1):
        rnd = np.random.default_rng(seed).standard_normal((6, 3))
        dirs = np.vstack([np.eye(3), -np.eye(3), rnd / np.linalg.norm(rnd, axis=1)[:, None]])
        best = dirs.sum(axis=1).max()
        radii = TUBE_RADII * 1.0
        k = int(np.flatnonzero(radii * best > 1.0 / 6.0)[0])
        out = certificate_module.empirical_tube_radius(field, np.zeros((1, 3)), np.eye(3), 0.0,
                                                       1.0, seed=seed)
        assert out["first_violation_radius"] == pytest.approx(radii[k], rel=1e-12)
        assert out["radius"] == pytest.approx(radii[k - 1], rel=1e-12)
    # premise: seed 1 draws a direction that beats the axes (sum > 1), seed 0 does not
    rnd1 = np.random.default_rng(1).standard_normal((6, 3))
    assert (rnd1 / np.linalg.norm(rnd1, axis=1)[:, None]).sum(axis=1).max() > 1.2
    default = certificate_module.empirical_tube_radius(field, np.zeros((1, 3)), np.eye(3), 0.0, 1.0)
    assert default == certificate_module.empirical_tube_radius(field, np.zeros((1, 3)), np.eye(3),
                                                               0.0, 1.0, seed=0)


def test_proposition1_sampled_K_is_seeded_and_rate_zero_gives_no_tube():
    field = _field(q=2.0, power=3)
    pts = np.array([[-0.2, 0.0], [0.5, 0.1]])
    a = certificate_module.proposition1_radius(field, pts, METRIC, 1.0, 1.0)
    assert a == certificate_module.proposition1_radius(field, pts, METRIC, 1.0, 1.0, seed=0)
    assert a["epsilon_sampled_K"] != certificate_module.proposition1_radius(
        field, pts, METRIC, 1.0, 1.0, seed=1)["epsilon_sampled_K"]
    # rate 0: epsilon = 0 at every margin, so no margin is chosen
    zero = certificate_module.proposition1_radius(field, pts, METRIC, 0.0, 1.0)
    assert zero["epsilon"] == 0.0 and zero["box_margin"] is None and zero["K_bound"] is None
    assert zero["capped"] is False and zero["epsilon_sampled_K"] is None


def test_proposition1_box_is_grown_per_axis_from_each_side():
    """x1 in [-0.6, 0.5] (x2 in [-0.9, 0.8]): the box grown by r has |x1| <= 0.6 + r, so for
    f1 = -x1 - q x1^3, K(r) = 6 q (0.6 + r) (only x1 enters)."""
    q, rate = 2.0, 1.0
    pts = np.array([[-0.6, 0.8], [0.5, -0.9], [0.0, 0.0]])
    out = certificate_module.proposition1_radius(_field(q=q, power=3), pts, METRIC, rate, 1.0)
    K = 6.0 * q * (0.6 + TUBE_RADII)
    eps = rate * 0.25 / (2 * 2 * K)
    best = int(np.argmax(np.minimum(eps, TUBE_RADII)))
    assert out["K_bound"] == pytest.approx(K[best], rel=1e-12)
    assert out["epsilon"] == pytest.approx(min(eps[best], TUBE_RADII[best]), rel=1e-12)


def test_contraction_on_the_samples_edge_and_a_positive_sos_bound():
    """Samples reaching x1 = -0.5 have rate exactly 0: not contracting along the samples. A
    positive lower bound certifies no more than the rate solved for (min(lower, 0))."""
    from _polyfield_imports import certificate_module as cm

    path, _ = _path_and_demos()
    x = np.array([[-0.5, 0.1], [0.0, 0.0]])
    demo = cm.Demonstration(np.array([0.0, 1.0]), x, np.zeros_like(x), name="d")
    out = certificate_module.contraction_certificate(
        _field(q=1.0), [path], [demo], METRIC, 0.3, required=True,
        sos_check={"lambda_min_lower_bound": [0.02, 0.5]})
    assert out["min_rate_samples"] == pytest.approx(0.0, abs=1e-15)
    assert out["contracting_along_samples"] is False
    assert out["certified_rate"] == 0.3


def test_contraction_tube_centres_are_two_per_piece_on_a_path_of_many_pieces():
    """TUBE_POINTS_PER_PATH // n_pieces points per piece, at least 2 (50 pieces: 2 each)."""
    from _polyfield_imports import certificate_module as cm

    breaks = np.linspace(0.0, 1.0, 51)
    a, b = np.array([0.3, -0.2]), np.array([-0.45, 0.1])
    ends = a[None] + (b - a)[None] * breaks[:, None]  # a straight line cut in 50 pieces
    coef = np.stack([0.5 * (ends[:-1] + ends[1:]), 0.5 * (ends[1:] - ends[:-1])], axis=1)
    path = cm.PiecewisePolynomialPath(breaks, coef)
    _, demo = _path_and_demos()
    field = _field(q=1.0)
    out = certificate_module.contraction_certificate(field, [path], [demo], METRIC, 0.3,
                                                     required=False)
    assert out["tube_empirical"] == certificate_module.empirical_tube_radius(
        field, path.dense(2), METRIC, 0.15, 0.5)


@pytest.mark.parametrize("tau", [1.0, 2.0])
def test_verified_at_exactly_the_tolerances(tau):
    """f = 0 with M = m I: lambda_max(sym(M J) + tau M) = tau m. With m = 1e-3 (tau = 1) or
    7.5e-4 (tau = 2) that is at most 1e-3 tau, and a certified rate of exactly (1 - 1e-3) tau
    passes: both limits are inclusive. Rates or eigenvalues beyond them fail."""
    from _polyfield_imports import certificate_module as cm

    m = 1e-3 if tau == 1.0 else 7.5e-4
    zero = PolynomialField(np.eye(2, dtype=int), np.zeros((2, 2)), 1.0)
    path, demo = _path_and_demos()
    metric = m * np.eye(2)
    limit = (1.0 - cm.RATE_TOLERANCE) * tau
    cert = certificate_module.contraction_certificate(
        zero, [path], [demo], metric, tau, required=True,
        sos_check={"lambda_min_lower_bound": [0.0]}, sos_tau=limit)
    assert cert["max_eig_path"] == pytest.approx(tau * m, rel=1e-12)
    assert cert["certified_rate"] == limit and cert["verified"] is True
    short = certificate_module.contraction_certificate(
        zero, [path], [demo], metric, tau, required=True,
        sos_check={"lambda_min_lower_bound": [0.0]}, sos_tau=0.75 * tau)
    assert short["verified"] is False
    over = certificate_module.contraction_certificate(
        zero, [path], [demo], 2.1 * metric, tau, required=True,
        sos_check={"lambda_min_lower_bound": [0.0]})
    assert over["max_eig_path"] > cm.RATE_TOLERANCE * tau and over["verified"] is False


def test_proposition1_K_is_the_largest_entrywise_gradient_norm():
    """f1 = -x1 - x1^2 - 2 x1 x2, f2 = -x2, M = diag(1, 0.25): grad sym(M J)_11 = (-2, -2),
    grad sym(M J)_12 = (-1, 0) (half of M_11 d(-2 x1)/dx1), the rest 0: K = max(sqrt 8, 1) =
    sqrt 8 for the bound and (exact central differences of a linear function) the samples."""
    field = PolynomialField(np.array([[1, 0], [0, 1], [2, 0], [1, 1]]),
                            np.array([[-1.0, 0.0], [0.0, -1.0], [-1.0, 0.0], [-2.0, 0.0]]), 1.0)
    out = certificate_module.proposition1_radius(field, np.array([[0.0, 0.0], [0.3, 0.2]]),
                                                 METRIC, 1.0, 1.0)
    K = np.sqrt(8.0)
    assert out["K_bound"] == pytest.approx(K, rel=1e-12)
    assert out["epsilon"] == pytest.approx(0.25 / (2 * 2 * K), rel=1e-12)
    assert out["epsilon_sampled_K"] == pytest.approx(0.25 / (2 * 2 * K), rel=1e-6)


def test_proposition1_with_K_below_one():
    """f1 = -x1 - 0.25 x1^2: K = 0.5 (any K > 0 gives a finite epsilon = 0.25 / (4 * 0.5))."""
    out = certificate_module.proposition1_radius(_field(q=0.25), np.zeros((1, 2)), METRIC, 1.0,
                                                 1.0)
    assert out["K_bound"] == pytest.approx(0.5, rel=1e-12)
    assert out["epsilon"] == pytest.approx(0.125, rel=1e-12)
    assert out["epsilon_sampled_K"] == pytest.approx(0.125, rel=1e-6)


def test_proposition1_sampled_K_of_a_quartic_field_stays_below_the_bound():
    """f1 = -x1 - x1^4: grad sym(M J)_11 = (-12 x1^2, 0), K(r) = 12 (0.5 + r)^2 on x1 in
    [-0.5, 0.5] grown by r. The sampled K (central differences at a 1e-6 step; their error
    here is 4 h^2) lies below the bound and within 10 % of it (2000 uniform points)."""
    pts = np.array([[-0.5, 0.0], [0.5, 0.1]])
    out = certificate_module.proposition1_radius(_field(q=1.0, power=4), pts, METRIC, 1.0, 1.0)
    r = out["box_margin"]
    assert out["K_bound"] == pytest.approx(12.0 * (0.5 + r) ** 2, rel=1e-12)
    sampled_K = 0.25 / (2 * 2 * out["epsilon_sampled_K"])
    assert 0.9 * out["K_bound"] < sampled_K <= out["K_bound"] * (1 + 1e-9)
