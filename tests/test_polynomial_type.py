"""``lfdbench.Polynomial`` (what a method's ``polynomial()`` hook hands the compiled RK45):
its checks, one error each, and the exact array types it keeps (writable, C-ordered int64
exponents and float64 coefficients, float scales), which the kernel is specialised on."""

import numpy as np
import pytest

from lfdbench.integrate import Polynomial


def test_it_keeps_its_own_c_ordered_int64_and_float64_copies_and_float_scales():
    E_in = np.asfortranarray(np.array([[1, 0], [0, 1], [2, 1]], dtype=np.int32))
    C_in = np.asfortranarray(np.array([[1, 2], [3, 4], [5, 6]], dtype=np.int32))
    p = Polynomial(E_in, C_in, input_scale=2, output_scale=3)
    assert p.exponents.dtype == np.int64 and p.coef.dtype == np.float64
    for a in (p.exponents, p.coef):
        assert a.flags.c_contiguous and a.flags.writeable and a.flags.owndata
    assert p.exponents.tolist() == E_in.tolist() and p.coef.tolist() == C_in.tolist()
    assert type(p.input_scale) is float and type(p.output_scale) is float
    assert (p.input_scale, p.output_scale) == (2.0, 3.0)
    E_in[0, 0] = 7  # a copy: the caller's array is not the polynomial's
    assert p.exponents[0, 0] == 1


def test_a_one_dimensional_field_is_accepted():
    """x' = -x in 1-D: one term, one dimension (shape (1, 1))."""
    p = Polynomial(np.array([[1]]), np.array([[-1.0]]))
    assert p.n_dims == 1 and p(np.array([[2.0]])).tolist() == [[-2.0]]


@pytest.mark.parametrize("exponents, coef, message", [
    (np.zeros((0, 2), int), np.zeros((0, 2)), "Polynomial.exponents must have shape (n_terms, n_dims), got (0, 2)"),
    (np.zeros((2, 0), int), np.zeros((2, 0)), "Polynomial.exponents must have shape (n_terms, n_dims), got (2, 0)"),
    (np.array([1, 0]), np.array([1.0, 0.0]), "Polynomial.exponents must have shape (n_terms, n_dims), got (2,)"),
    (np.array([[1, -1]]), np.array([[1.0, 0.0]]), "Polynomial.exponents must be non-negative integers"),
    (np.array([[1.0, 0.0]]), np.array([[1.0, 0.0]]), "Polynomial.exponents must be non-negative integers"),
    (np.array([[1, 0]]), np.array([[1.0, 0.0, 0.0]]), "Polynomial.coef must have shape (1, 2) (n_terms, n_dims) like the exponents, got (1, 3)"),
])
def test_a_bad_array_is_one_error_naming_it(exponents, coef, message):
    with pytest.raises(ValueError) as err:
        Polynomial(exponents, coef)
    assert str(err.value) == message


@pytest.mark.parametrize("key, value", [("input_scale", True), ("input_scale", 0.0),
                                        ("output_scale", float("inf")), ("output_scale", "1")])
def test_a_bad_scale_is_one_error_naming_it(key, value):
    with pytest.raises(ValueError) as err:
        Polynomial(np.array([[1, 0]]), np.array([[1.0, 0.0]]), **{key: value})
    assert str(err.value) == f"Polynomial.{key} must be a positive finite number, got {value!r}"



def test_evaluating_integer_states_gives_floats():
    """f(x) = 4 ((x1 / 2)^2, x2 / 2) at integer states: the float values."""
    poly = Polynomial(np.array([[2, 0], [0, 1]]), np.eye(2), input_scale=2.0, output_scale=4.0)
    V = poly(np.array([[2, 4], [-2, 0]]))
    assert V.dtype == np.float64 and V.tolist() == [[4.0, 8.0], [4.0, 0.0]]
