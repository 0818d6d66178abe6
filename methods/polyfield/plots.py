"""The field plot of a fitted 2-D polynomial field, like the seed paper's Figure 3.

The harness's field plot (:func:`lfdbench.plot_field`: demonstrations dotted,
the field as a streamplot) with what only a polynomial contraction fit has:
its piecewise-polynomial fit of the demonstrations (solid) and, where the model
reports a contraction certificate, the region where the field is
``tau/2``-contracting (light) and the empirical contraction tube around the
fitted paths (dark).
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from lfdbench import Demonstration, plot_field as plot_any_field

from .contraction import max_eigenvalue


def plot_field(model, demos: Sequence[Demonstration], path, **kwargs) -> Path:
    """Write a PNG of a fitted 2-D polynomial field (``kwargs`` as :func:`lfdbench.plot_field`).

    Parameters
    ----------
    model : PolynomialVectorField
        Fitted: ``field_`` (with ``jacobian``), ``paths_`` (fitted paths with
        ``dense()``), ``fit_info_["certificate"]`` when contracting.
    demos : sequence of Demonstration
    path : str or Path
    """
    cert = (getattr(model, "fit_info_", None) or {}).get("certificate") or {}
    field = getattr(model, "field_", None)
    fitted = getattr(model, "paths_", None) or []

    def layers(ax, GX, GY, grid):
        legend = []
        if not (cert and field is not None and hasattr(field, "jacobian")):
            return legend
        metric = np.asarray(getattr(model, "metric_", np.eye(2)), float)
        tube = cert.get("tube_empirical") or {}
        rate = tube.get("rate", 0.5 * cert.get("tau", 0.0))
        lam = max_eigenvalue(field, grid, metric, rate).reshape(GX.shape)
        ax.contourf(GX, GY, (lam <= 0).astype(float), levels=[0.5, 1.5], colors=["#ffd8a8"],
                    zorder=0)
        legend.append(("#ffd8a8", f"contracting at rate {rate:.3g} (sampled)"))
        radius = tube.get("radius") or 0.0
        if radius > 0 and fitted:
            from scipy.spatial import cKDTree

            # only "within the radius" matters: a bounded query prunes the rest (inf there)
            dist, _ = cKDTree(np.vstack([p.dense(256) for p in fitted])).query(
                grid, distance_upper_bound=np.nextafter(radius, np.inf))
            ax.contourf(GX, GY, (dist.reshape(GX.shape) <= radius).astype(float),
                        levels=[0.5, 1.5], colors=["#f08c00"], zorder=1)
            legend.append(("#f08c00", f"empirical tube, radius {radius:.3g}"))
        return legend

    name = getattr(model, "name", "") or type(model).__name__
    verified = cert.get("verified")
    title = f"{name}" + ("" if verified is None else f" (certificate verified: {verified})")
    curves = [(p.dense(64), "polynomial fit", "#c92a2a") for p in fitted]
    return plot_any_field(model, demos, path, layers=layers, curves=curves, title=title, **kwargs)
