"""A non-learned reference field that shows the iiwa task is solvable."""

from __future__ import annotations

import numpy as np

from lfdbench import Interval, Method


class DemoTrackingField(Method):
    """A non-learned reference field: pull towards the demonstration a little ahead.

    ``f(x) = gain * (x_demo[i(x) + lookahead] - x)`` where ``i(x)`` is the
    nearest demonstration sample (the index is clamped at the last sample, so
    the field converges to the goal). It is contracting towards the
    demonstration near it; the iiwa tests and benchmark use it to check the
    task is solvable. It is not a method of the benchmark.

    Parameters
    ----------
    gain : float
        1/s.
    lookahead : float
        s.
    """

    name = "demo_tracking"
    version = "1"
    reference = "reference field for the iiwa task checks"
    param_constraints = {"gain": Interval(float, 0, None, closed="neither"),
                         "lookahead": Interval(float, 0, None)}

    def __init__(self, gain: float = 2.0, lookahead: float = 0.5):
        self.gain = gain
        self.lookahead = lookahead

    def fit(self, demos):
        states, targets = [], []
        for d in demos:
            shift = max(1, int(round(self.lookahead / d.dt)))
            idx = np.minimum(np.arange(d.n_steps) + shift, d.n_steps - 1)
            states.append(d.x)
            targets.append(d.x[idx])
        self.states_ = np.concatenate(states)
        self.targets_ = np.concatenate(targets)
        return self

    def predict(self, X):
        self._check_fitted()
        X = np.atleast_2d(np.asarray(X, float))
        d2 = ((X[:, None, :] - self.states_[None]) ** 2).sum(-1)
        nearest = np.argmin(d2, axis=1)
        return float(self.gain) * (self.targets_[nearest] - X)
