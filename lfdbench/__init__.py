"""lfdbench: a benchmark harness for learning stable vector fields from demonstrations.

Everything a plugin may rely on is exported here (and listed in ``__all__``);
the submodules behind it are the harness's own and may change.

- contract: :class:`Method`, :class:`Task`, :class:`Demonstration`,
  :class:`EvalResult`, :class:`MetricSpec`, :class:`ReferenceTable`,
  :func:`validate_demos`, :func:`load_model`, :func:`resolve_seed`;
- parameter constraints: :class:`Interval`, :class:`Options`, :class:`Boolean`,
  :class:`String`, :class:`Mapping`, :class:`Sequence`, :class:`Matrix`, :class:`Check`;
- rollouts: :func:`integrate_field`, :func:`finalize_trajectory`,
  :class:`IntegratorSettings`, :class:`Trajectory`, :class:`Polynomial` (a field
  the integrator runs compiled), :class:`CompiledField` (a field and its Jacobian as
  compiled functions, for the compiled stiff fallback);
- metrics: :func:`mean_pointwise_error`, :func:`dtw_distance`, :func:`min_dtw_distance`,
  :func:`normalised_dtw`, :func:`discrete_frechet`, :func:`discrete_frechet_batch`,
  :func:`swept_error_area`, :func:`grid_starts`;
- outputs: :func:`save_png`, :func:`plot_field` (any 2-D field), :func:`atomic_write_bytes`, :func:`atomic_write_text`,
  :func:`atomic_write_json`, :func:`atomic_write_npz`;
- :func:`single_threaded` (BLAS/OpenMP on one thread inside a block);
- :func:`import_numba` (numba with the harness's disk cache of compiled kernels,
  :func:`numba_cache_folder`), :func:`njit` and :func:`cfunc` (with the harness's compile
  options), :func:`field_signatures` (a :class:`CompiledField`'s) and :func:`numba_version`
  (for a plugin's record), for a plugin that compiles its own;
- :func:`progress_bar` (a long step's progress: a job's stage, a bar, or plain lines);
- the Python API, :mod:`lfdbench.api`: ``run``, ``sweep``, ``load_run``, ``records``,
  ``report`` (``run``, ``sweep``, ``load_run`` also from ``lfdbench``; ``records`` and
  ``report`` are submodule names here, so use ``lfdbench.api.records`` / ``.report``);
- errors: :class:`LfdBenchError` and its subclasses.
"""

from .demos import Demonstration, validate_demos
from .errors import (ConfigError, ContractError, FitFailed, InvalidDemonstrationError,
                     LfdBenchError, OutputError, UnknownPluginError)
from .figures import plot_field, save_png
from .integrate import (CompiledField, IntegratorSettings, Polynomial, Trajectory,
                        finalize_trajectory, integrate_field)
from .method import Method, NotFittedError, load_model, resolve_seed
from .metrics import (discrete_frechet, discrete_frechet_batch, dtw_distance, grid_starts,
                      mean_pointwise_error, min_dtw_distance, normalised_dtw, swept_error_area)
from .params import (Boolean, Check, Constraint, Interval, Mapping, Matrix, Options, Sequence,
                     String, validate_params)
from .records import atomic_write_bytes, atomic_write_json, atomic_write_npz, atomic_write_text
from .task import EvalResult, MetricSpec, ReferenceTable, Task
from .threads import single_threaded
from .compiled import cfunc, field_signatures, import_numba, njit, numba_cache_folder, numba_version
from .progress import progress_bar
from . import api
from .api import load_run, run, sweep

__version__ = "0.1.0"

__all__ = [
    "Demonstration", "validate_demos", "Method", "NotFittedError", "Task", "EvalResult",
    "MetricSpec", "ReferenceTable", "load_model", "resolve_seed",
    "Constraint", "Interval", "Options", "Boolean", "String", "Mapping", "Sequence", "Matrix",
    "Check", "validate_params",
    "IntegratorSettings", "Polynomial", "CompiledField", "Trajectory", "integrate_field", "finalize_trajectory",
    "mean_pointwise_error", "dtw_distance", "min_dtw_distance", "normalised_dtw",
    "discrete_frechet", "discrete_frechet_batch", "swept_error_area", "grid_starts",
    "save_png", "plot_field", "atomic_write_bytes", "atomic_write_text", "atomic_write_json", "atomic_write_npz",
    "single_threaded", "import_numba", "njit", "cfunc", "field_signatures", "numba_cache_folder",
    "numba_version",
    "progress_bar",
    "api", "run", "sweep", "load_run",
    "LfdBenchError", "ConfigError", "ContractError", "FitFailed", "InvalidDemonstrationError",
    "OutputError", "UnknownPluginError", "__version__",
]
