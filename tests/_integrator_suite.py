"""The fast integrator test files as one module, for ``scripts/mutation_triage.py`` (which takes
one test file; issue #20, tests/MUTATIONS.md): not collected by pytest (no ``test_`` prefix).

    python scripts/mutation_triage.py lfdbench.integrate x__march tests/_integrator_suite.py
"""
from test_integrator_rules import *  # noqa: F401,F403
from test_integrator_compiled import *  # noqa: F401,F403
from test_finalize_trajectory import *  # noqa: F401,F403
from test_integrator_settings import *  # noqa: F401,F403
from test_polynomial_type import *  # noqa: F401,F403
from test_integrate_field_rules import *  # noqa: F401,F403
from test_march import *  # noqa: F401,F403
from test_take_step import *  # noqa: F401,F403
from test_integrator_starts import *  # noqa: F401,F403
