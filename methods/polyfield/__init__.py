"""VF-P and CVF-P: polynomial vector fields fitted to piecewise-polynomial paths.

El Khadir, Varley and Sindhwani, "Teleoperator Imitation with Continuous-time
Safety" (RSS 2019), Sections III-IV. One estimator, two plugins: VF-P is
CVF-P with the contraction constraint off. The modules, in the order they
build on each other:

- :mod:`.basis`: monomials of degree ``<= d`` in ``n`` variables, their
  values and Jacobians on batches (power tables);
- :mod:`.field`: :class:`~.field.PolynomialField`, ``f(x) = L g(x / L)``;
- :mod:`.paths`: each demonstration as a piecewise-polynomial path in time;
- :mod:`.loss`: the least-squares loss along the paths, integrated exactly;
- :mod:`.sos`: sum-of-squares matrix constraints on an interval, the conic
  program and its solvers (Clarabel, SCS directly; any through cvxpy);
- :mod:`.contraction`: the constraint ``-sym(M J_f) - tau M`` and its eigenvalues;
- :mod:`.tube`: the same constraint on a tube ``|delta| <= r`` around each path piece,
  an SOS condition in ``(u, delta)`` with S-procedure multipliers, and its check;
- :mod:`.lyapunov`: a fixed quadratic ``V`` decreasing on a region around the data
  (off the paths: no spurious attractor there), an SOS condition in ``x``, and its check;
- :mod:`.certificate`: the solver-independent check of a fitted field;
- :mod:`.estimator`: :class:`VFP` and :class:`CVFP`;
- :mod:`.plots`: the field plot a run writes as ``field.png``.
"""

from .estimator import CVFP, VFP

__all__ = ["CVFP", "VFP"]
