"""The one place the tests import CVF-P internals from (the plugin package methods/polyfield/)."""

from lfdbench.methods.polyfield import certificate as certificate_module  # noqa: F401
from lfdbench.methods.polyfield import estimator as estimator_module  # noqa: F401
from lfdbench.methods.polyfield import sos as sos_module  # noqa: F401
from lfdbench.methods.polyfield import CVFP  # noqa: F401
from lfdbench.methods.polyfield.certificate import (RATE_TOLERANCE,  # noqa: F401
                                                    check_interval_certificate,
                                                    contraction_certificate)
from lfdbench.methods.polyfield.contraction import (contraction_matrices,  # noqa: F401
                                                    path_degree_bound)
from lfdbench.methods.polyfield.field import PolynomialField  # noqa: F401
from lfdbench.methods.polyfield.sos import interval_sos_form  # noqa: F401
from lfdbench.methods.polyfield.contraction import path_vertices  # noqa: F401
from lfdbench.methods.polyfield.paths import PiecewisePolynomialPath  # noqa: F401
from lfdbench.methods.polyfield.contraction import (any_positive_eigenvalue,  # noqa: F401
                                                    largest_eigenvalues, max_largest_eigenvalue)
from lfdbench.methods.polyfield.contraction import _below as shown_below  # noqa: F401
