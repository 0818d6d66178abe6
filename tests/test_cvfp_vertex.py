"""CVF-P's vertex form: where the constrained matrix is affine along each piece (SOS degree
<= 1), the program imposes it at the pieces' shared end points instead of Dette-Studden Gram
matrices per piece. Same feasible set, so the same optimum; the certificate still checks the
SOS identity on every piece from the model and must reject a wrong one."""

from __future__ import annotations

import numpy as np
import pytest
from _polyfield_imports import CVFP, PiecewisePolynomialPath, path_vertices

from lfdbench.tasks.lasa import LASA


@pytest.fixture(scope="module")
def angle():
    return LASA(shape="Angle").load().fit_sets()["main"]


def _fit(demos, vertex, **kw):
    model = CVFP(degree=2, **kw)
    model._vertex_form = vertex
    return model.fit(demos)


@pytest.fixture(scope="module")
def pair(angle):
    return _fit(angle, False), _fit(angle, True)


def test_vertex_form_has_one_block_per_shared_end_point(pair):
    gram, vertex = pair
    pieces = vertex.fit_info_["n_pieces"]
    solve = vertex.fit_info_["solve"]
    assert solve["sos_form"] == "odd, vertex"
    assert solve["n_vertices"] == pieces + len(vertex.paths_)  # neighbours share an end
    assert solve["n_psd_blocks"] == solve["n_vertices"] and solve["n_equalities"] == 0
    assert gram.fit_info_["solve"]["n_psd_blocks"] == 2 * pieces


def test_vertex_form_reaches_the_same_optimum_and_certifies(pair, angle):
    gram, vertex = pair
    assert gram.fit_info_["certificate"]["verified"] and vertex.fit_info_["certificate"]["verified"]
    assert vertex.fit_info_["loss"] == pytest.approx(gram.fit_info_["loss"], rel=1e-6)
    X = np.vstack([d.x for d in angle])
    scale = np.abs(gram.predict(X)).max()
    assert np.abs(vertex.predict(X) - gram.predict(X)).max() < 1e-4 * scale


def test_vertex_form_in_cvxpy_matches_the_direct_one(pair, angle):
    modelled = CVFP(degree=2, formulation="cvxpy").fit(angle)
    assert modelled.fit_info_["solve"]["sos_form"] == "odd, vertex"
    assert modelled.fit_info_["certificate"]["verified"]
    assert modelled.fit_info_["loss"] == pytest.approx(pair[1].fit_info_["loss"], rel=1e-6)


def test_vertex_grams_swapped_end_for_start_are_rejected(pair, angle):
    """V belongs to u = 1 (the piece's end), W to u = -1: the wrong way round the identity
    fails by the change of P along the piece, and the certificate must say so."""
    vertex = pair[1]
    swapped = [[W, V] for V, W in vertex.grams_]
    out = vertex.certify(angle, grams=swapped)
    assert out["sos"]["identity_residual_max"] > 1e3 * vertex.fit_info_["certificate"]["sos"][
        "identity_residual_max"]
    assert out["verified"] is False


def test_vertex_certificate_rejects_a_field_just_short_of_tau(pair, angle):
    """Adding 0.01 tau I to the Jacobian everywhere leaves the Gram matrices 0.01 tau short
    of the identity at the active end points: rate 0.99 tau < (1 - 1e-3) tau."""
    vertex = pair[1]
    field = vertex.field_
    coef = field.coef.copy()
    linear = np.flatnonzero(field.exponents.sum(axis=1) == 1)  # x_j -> row with e_j
    for j, k in enumerate(linear[np.argmax(field.exponents[linear], axis=1).argsort()]):
        coef[k, j] += 0.01 * vertex.tau
    from dataclasses import replace
    out = vertex.certify(angle, field=replace(field, coef=coef))
    assert out["certified_rate"] < (1 - 1e-3) * vertex.tau
    assert out["verified"] is False


def test_path_vertices_share_ends_and_keep_gaps():
    t = np.linspace(0.0, 1.0, 40)
    x = np.stack([t, t ** 2], axis=1)
    path = PiecewisePolynomialPath.fit(t, x, 1, 4)
    vertices, ends = path_vertices([path, path])
    assert len(vertices) == 2 * 5 and ends.tolist()[:4] == [[0, 1], [1, 2], [2, 3], [3, 4]]
    assert ends.tolist()[4] == [5, 6]
    coef = path.coef.copy()
    coef[2, 0] += 1e-6  # piece 2 moved: off both neighbours
    vertices, ends = path_vertices([PiecewisePolynomialPath(path.breaks, coef)])
    assert len(vertices) == 5 + 2 and ends.tolist()[2:] == [[3, 4], [5, 6]]
    one, ends = path_vertices([path, path], constant=True)
    assert one.shape == (1, 2) and not ends.any()
