"""The one disk cache of compiled (numba) kernels, set before numba is imported.

numba reads ``NUMBA_CACHE_DIR`` once, when it is imported, so every module that compiles
kernels (the harness's RK45 in :mod:`lfdbench._rk45`, a plugin's own) imports numba
through :func:`import_numba`: all of them then load from, and write to, the same folder.
:func:`njit` compiles with the one set of options they share. Importing this module does not
import numba (process starts stay cheap).
"""

from __future__ import annotations

import os
from pathlib import Path


def numba_cache_folder() -> Path:
    """Where numba keeps the compiled kernels: ``$NUMBA_CACHE_DIR`` if set, else
    ``$LFDBENCH_CACHE/numba`` (default ``~/.cache/lfdbench/numba``)."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return Path(os.environ["NUMBA_CACHE_DIR"])
    root = os.environ.get("LFDBENCH_CACHE") or Path.home() / ".cache" / "lfdbench"
    return Path(root) / "numba"


def numba_version() -> str:
    """numba's installed version (``"not installed"`` if absent), looked up without importing
    it: what a plugin's ``choices()`` records about its compiled kernels."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("numba")
    except PackageNotFoundError:
        return "not installed"


def import_numba():
    """The ``numba`` module, imported with ``NUMBA_CACHE_DIR`` set to
    :func:`numba_cache_folder` (unless the environment already sets it).

    Raises
    ------
    ImportError
        numba is not installed.
    """
    os.environ.setdefault("NUMBA_CACHE_DIR", str(numba_cache_folder()))
    import warnings

    import numba
    from numba.core.errors import NumbaExperimentalFeatureWarning

    # the kernels take fields as first-class functions (cfuncs, field_signatures), which numba
    # calls experimental; they are tested here against scipy's solvers
    warnings.filterwarnings("ignore", message=".*First-class function type",
                            category=NumbaExperimentalFeatureWarning)
    return numba


def njit(*signature, cache: bool = True):
    """``numba.njit`` with the options every lfdbench kernel uses: cached on disk (``cache``),
    no fast-math (results as written), the GIL released, numpy's error model (a division by
    zero gives inf or nan, as in numpy, instead of raising).

    Parameters
    ----------
    *signature : str, optional
        An explicit signature: the kernel is compiled (or loaded) at once, for it only.
    cache : bool
        False for a helper compiled into cached kernels that call it.
    """
    return import_numba().njit(*signature, cache=cache, nogil=True, fastmath=False,
                               error_model="numpy")


def field_signatures():
    """The numba signatures of a compiled field and of its Jacobian, as the integrator's
    compiled stiff solver calls them (:mod:`lfdbench._bdf`): ``(X, floats, ints, out)``
    with ``X`` the states ``(k, n_dims)``, the field's fitted numbers packed into ``floats``
    (float64) and ``ints`` (int64), and ``out`` the velocities ``(k, n_dims)`` or the
    Jacobians ``(k, n_dims, n_dims)``, written in place (non-finite values allowed).

    Returns
    -------
    (numba signature, numba signature)
        The field's and the Jacobian's.
    """
    types = import_numba().types
    X, floats, ints = types.float64[:, ::1], types.float64[::1], types.int64[::1]
    return (types.void(X, floats, ints, types.float64[:, ::1]),
            types.void(X, floats, ints, types.float64[:, :, ::1]))


def cfunc(signature, cache: bool = True):
    """``numba.cfunc`` with :func:`njit`'s options: a compiled function the integrator's
    kernels call through its address (a field or Jacobian of :func:`field_signatures`), so
    that they compile and cache once for every field."""
    return import_numba().cfunc(signature, cache=cache, nopython=True, fastmath=False,
                                error_model="numpy")
