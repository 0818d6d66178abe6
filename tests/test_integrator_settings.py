"""``IntegratorSettings`` accepts every scipy solver and valid number, and rejects each bad
setting with one error naming it (the ``integrator.*`` keys of conf/config.yaml)."""

import pytest

from lfdbench import ConfigError
from lfdbench.integrate import IntegratorSettings


@pytest.mark.parametrize("method", ["RK45", "RK23", "DOP853", "Radau", "BDF", "LSODA"])
def test_every_scipy_solver_is_accepted(method):
    assert IntegratorSettings(method=method).method == method


@pytest.mark.parametrize("kwargs, message", [
    ({"method": "rk45"}, "integrator.method: unknown scipy method 'rk45'"),
    ({"rtol": 0}, "integrator.rtol must be a positive number, got 0"),
    ({"atol": -1e-6}, "integrator.atol must be a positive number, got -1e-06"),
    ({"fallback_tol_factor": "big"}, "integrator.fallback_tol_factor must be a positive number, got 'big'"),
    ({"fallback": "lsoda"}, "integrator.fallback must be one of ('bdf', 'radau', 'none'), got 'lsoda'"),
    ({"windows": 0}, "integrator.windows must be a positive integer, got 0"),
    ({"max_evals": True}, "integrator.max_evals must be a positive integer, got True"),
    ({"fallback_max_evals": 2.5}, "integrator.fallback_max_evals must be a positive integer, got 2.5"),
])
def test_a_bad_setting_is_one_error_naming_it(kwargs, message):
    with pytest.raises(ConfigError) as err:
        IntegratorSettings(**kwargs)
    assert str(err.value) == message


def test_the_record_of_the_settings_names_the_library_and_every_field():
    """What a run record stores under ``integrator`` (as in the committed records,
    e.g. results/iiwa_fig6/*/run.json): the library and each setting by name."""
    assert IntegratorSettings().as_dict() == {
        "library": "scipy.integrate (OdeSolver, stepped by lfdbench)", "method": "RK45",
        "rtol": 1e-06, "atol": 1e-06, "windows": 30, "max_evals": 2000, "fallback": "bdf",
        "fallback_max_evals": 10000, "fallback_tol_factor": 0.001}
    assert IntegratorSettings(method="BDF", windows=3).as_dict()["method"] == "BDF"
    assert IntegratorSettings(method="BDF", windows=3).as_dict()["windows"] == 3
