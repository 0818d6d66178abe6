"""CVF-P with a fixed quadratic Lyapunov function decreasing on a region around the data."""

from __future__ import annotations

import numpy as np
import pytest

from lfdbench.errors import ConfigError
from lfdbench.methods.polyfield import CVFP, lyapunov, sos

#: Sshape, degree 5, tau 0.1: the fit without the condition has points of the region where
#: |x|^2 grows (it parks grid starts away from the goal)
SETTING = {"degree": 5, "tau": 0.1}


@pytest.fixture(scope="module")
def sshape():
    from lfdbench.tasks.lasa import LASA

    return LASA(shape="Sshape").load().fit_sets()["main"]


@pytest.fixture(scope="module")
def off_fit(sshape):
    return CVFP(**SETTING).fit(sshape)


@pytest.fixture(scope="module")
def decrease_fit(sshape):
    return CVFP(**SETTING, lyapunov="identity").fit(sshape)


def _scaled(field):
    return lambda X: field(X * field.scale) / field.scale


def test_the_gram_maps_and_the_checker_agree_on_the_same_polynomial():
    """svec(Q) -> monomial coefficients (the program) against z^T Q z at points (checker)."""
    form = lyapunov.decrease_form(5, 2)
    P = np.array([[1.5, 0.3], [0.3, 0.5]])
    level = 1.7
    rng = np.random.default_rng(3)
    grams = []
    for k in form.block_sizes:
        G = rng.standard_normal((k, k))
        grams.append(G @ G.T)
    coef = sum(g @ sos.matrix_to_svec(Q) for g, Q in
               zip(lyapunov.gram_maps(form, P, level), grams))
    X = lyapunov.random_region_points(P, level, 50, seed=4)
    mono = np.prod(X[:, None, :] ** form.identity_exponents[None], axis=2)
    values = lyapunov.sos_values(form, grams, P, level, X)
    assert np.allclose(mono @ coef, values, rtol=1e-10, atol=1e-10 * np.abs(values).max())


def test_the_decrease_maps_reproduce_q_at_points():
    form = lyapunov.decrease_form(3, 2)
    from lfdbench.methods.polyfield.basis import monomial_exponents
    from lfdbench.methods.polyfield.field import PolynomialField

    E = monomial_exponents(2, 3, False)
    C = np.random.default_rng(5).standard_normal((len(E), 2))
    P = np.array([[2.0, -0.4], [-0.4, 1.0]])
    maps, offset = lyapunov.decrease_maps(E, P, 0.3, form)
    X = np.random.default_rng(6).uniform(-1, 1, (40, 2))
    mono = np.prod(X[:, None, :] ** form.identity_exponents[None], axis=2)
    field = PolynomialField(E, C, 1.0)
    assert np.allclose(mono @ (maps @ C.reshape(-1) + offset),
                       lyapunov.decrease_values(field, P, 0.3, X), atol=1e-10)


def test_the_decrease_fit_is_verified_by_the_independent_checker(decrease_fit):
    cert = decrease_fit.fit_info_["certificate"]
    assert cert["verified"] is True
    dc = cert["decrease_certified"]
    assert dc["verified"] and dc["identity_residual_rel"] < 1e-6
    assert dc["decrease_min"] >= -1e-6
    assert dc["certified_rate"] >= (1 - 1e-3) * dc["required_rate"]
    assert dc["required_rate"] == 0.01 and dc["solved_rate"] > dc["required_rate"]
    record = decrease_fit.fit_info_["decrease"]
    assert record["lyapunov"] == "identity" and record["P"] == [[1.0, 0.0], [0.0, 1.0]]
    # the region holds the data's box: every training sample has V = |x / L|^2 <= c
    scale = decrease_fit.field_.scale
    X = np.vstack([p.dense() for p in decrease_fit.paths_]) / scale
    assert (X ** 2).sum(axis=1).max() <= record["level"]
    assert "dV/dt" in decrease_fit.choices()["lyapunov"]


def test_the_fit_without_the_condition_is_rejected(sshape, off_fit, decrease_fit):
    """The near miss: today's fit grows |x|^2 somewhere in the region; the checker says so."""
    d = decrease_fit.decrease_
    X = lyapunov.random_region_points(np.eye(2), d["level"], 4000, seed=2)
    q = lyapunov.decrease_values(_scaled(off_fit.field_), np.eye(2), d["rate"], X)
    assert q.min() < 0
    # its field under the decrease fit's Gram matrices: the identity fails, so does the check
    cert = decrease_fit.certify(sshape, field=off_fit.field_)
    assert cert["verified"] is False and cert["decrease_certified"]["verified"] is False


def test_an_indefinite_gram_matrix_is_rejected(sshape, decrease_fit):
    grams = [Q.copy() for Q in decrease_fit.decrease_grams_]
    grams[0][0, 0] -= 10.0 * np.abs(grams[0]).max()
    cert = decrease_fit.certify(sshape, decrease_grams=grams)
    dc = cert["decrease_certified"]
    assert cert["verified"] is False and dc["gram_min_eig"] < 0
    assert dc["certified_rate"] < dc["required_rate"]


def test_the_demonstration_metric_is_recorded(sshape):
    fit = CVFP(**SETTING, lyapunov="demonstrations").fit(sshape)
    record = fit.fit_info_["decrease"]
    P = np.array(record["P"])
    assert np.trace(P) == pytest.approx(2.0, rel=1e-6)
    assert np.linalg.eigvalsh(P)[0] >= 0.1 - 1e-9
    est = record["P_estimate"]
    # the SDP's optimum is no worse than the identity, which is feasible for it
    assert est["objective"] <= est["objective_identity"] + 1e-7
    assert 0.0 <= est["fraction_decreasing"] <= 1.0
    assert fit.fit_info_["certificate"]["verified"] is True


def test_off_is_todays_program(off_fit):
    """lyapunov None: no extra blocks, nothing recorded, and the parameter stays out of ids."""
    assert CVFP().lyapunov is None and "lyapunov" in CVFP.added_params
    assert CVFP.added_params["lyapunov"] is None
    assert CVFP.added_params["lyapunov_rate"] == CVFP().lyapunov_rate
    info = off_fit.fit_info_
    assert "decrease" not in info and "decrease_certified" not in info["certificate"]
    assert info["solve"]["n_psd_blocks"] == 2 * info["n_pieces"]
    assert "decrease_gram_block_sizes" not in info["solve"]


def test_bad_settings_are_config_errors(sshape):
    with pytest.raises(ConfigError, match="lyapunov"):
        CVFP(lyapunov="quadratic").fit(sshape)
    with pytest.raises(ConfigError, match="goal_equilibrium"):
        CVFP(lyapunov="identity", goal_equilibrium=False).fit(sshape)
