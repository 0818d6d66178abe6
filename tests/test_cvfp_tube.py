"""CVF-P with a certified tube: ``-sym(M J_f(x_p(t) + delta)) >= tau M`` for ``|delta| <= r``."""

from __future__ import annotations

import numpy as np
import pytest

from lfdbench.errors import ConfigError
from lfdbench.methods.polyfield import CVFP, tube
from lfdbench.methods.polyfield import sos
from lfdbench.methods.polyfield.field import PolynomialField

#: Angle, degree 3, tau 1: the curve-only fit contracts at rate tau on the paths but not on
#: the 3 mm tube around them, which the tube program then certifies
SETTING = {"degree": 3, "tau": 1.0}
RADIUS = 3.0


@pytest.fixture(scope="module")
def angle():
    from lfdbench.tasks.lasa import LASA

    return LASA(shape="Angle").load().fit_sets()["main"]


@pytest.fixture(scope="module")
def curve_fit(angle):
    return CVFP(**SETTING).fit(angle)


@pytest.fixture(scope="module")
def tube_fit(angle):
    return CVFP(**SETTING, tube_radius=RADIUS).fit(angle)


def test_the_gram_maps_and_the_checker_agree_on_the_same_polynomial():
    """svec(Q) -> identity coefficients (the program) against Phi^T Q Phi at points (checker)."""
    form = tube.tube_sos_form(4, 2)
    rng = np.random.default_rng(3)
    grams = []
    for k in form.block_sizes:
        G = rng.standard_normal((k, k))
        grams.append(G @ G.T)
    coef = sum(g @ sos.matrix_to_svec(Q) for g, Q in zip(form.gram_maps(), grams))
    Z = tube.random_tube_points(2, 50, seed=4)
    values = form.sos_values([grams], Z)[0]  # (N, 2, 2)
    a, b = sos.vech_pairs(2)
    basis = tube.tensor_chebyshev(Z, form.identity_exponents)
    from_coef = basis @ coef.reshape(len(form.identity_exponents), len(a))
    assert np.allclose(from_coef, values[:, a, b], rtol=1e-10, atol=1e-10 * np.abs(values).max())


def test_the_tube_fit_is_verified_by_the_independent_checker(tube_fit):
    cert = tube_fit.fit_info_["certificate"]
    assert cert["verified"] is True
    tc = cert["tube_certified"]
    assert tc["verified"] and tc["radius"] == RADIUS
    assert tc["certified_rate"] >= (1 - 1e-3) * SETTING["tau"]
    assert tc["max_eig_sampled"] <= 0.0
    assert cert["sos"]["identity_residual_rel"] < 1e-6
    assert tube_fit.fit_info_["solve"]["sos_form"] == "tube"
    # the sampled tube (rate tau / 2, radii on a geometric grid) first fails beyond the radius
    first = cert["tube_empirical"]["first_violation_radius"]
    assert first is None or first > RADIUS
    assert "radius 3.0" in tube_fit.choices()["tube"]


def test_the_curve_only_fit_is_rejected_on_the_tube(angle, curve_fit, tube_fit):
    """The near miss: the paper's fit contracts on the paths but not on the 3 mm tube."""
    assert curve_fit.fit_info_["certificate"]["verified"] is True
    sampled = tube.sampled_tube_eigenvalues(curve_fit.field_, curve_fit.paths_,
                                            curve_fit.metric_, SETTING["tau"], RADIUS)
    assert sampled["max_eig"] > 1e-3 * SETTING["tau"]
    # its field under the tube fit's Gram matrices: the identity fails, so does the check
    cert = tube_fit.certify(angle, field=curve_fit.field_)
    assert cert["verified"] is False and cert["tube_certified"]["verified"] is False


def test_a_perturbed_coefficient_is_rejected(angle, tube_fit):
    field = tube_fit.field_
    coef = field.coef.copy()
    k = int(np.argmax(np.abs(coef[:, 0])))
    coef[k, 0] *= 1.05
    bad = PolynomialField(field.exponents, coef, field.scale)
    cert = tube_fit.certify(angle, field=bad)
    assert cert["verified"] is False
    assert cert["certified_rate"] < (1 - 1e-3) * SETTING["tau"]


def test_radius_zero_is_the_curve_program(angle, curve_fit):
    """r = 0: the tube form has the curve program's feasible fields, so the same optimum."""
    zero = CVFP(**SETTING, tube_radius=0.0).fit(angle)
    assert zero.fit_info_["solve"]["sos_form"] == "tube"
    assert zero.fit_info_["certificate"]["verified"] is True
    a, b = zero.field_.coef, curve_fit.field_.coef
    assert np.abs(a - b).max() <= 1e-4 * np.abs(b).max()
    assert zero.fit_info_["loss"] == pytest.approx(curve_fit.fit_info_["loss"], rel=1e-6)


def test_a_negative_radius_is_a_config_error(angle):
    with pytest.raises(ConfigError, match="tube_radius"):
        CVFP(tube_radius=-1.0).fit(angle)


def test_the_default_is_the_curve_program(curve_fit):
    assert CVFP().tube_radius is None
    assert curve_fit.fit_info_["solve"]["sos_form"] == "even"
    assert "tube_certified" not in curve_fit.fit_info_["certificate"]
