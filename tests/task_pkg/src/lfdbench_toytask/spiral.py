"""Demonstrations of x' = A x (a stable spiral) from a few starts; metrics in metres."""

import numpy as np
from scipy.linalg import expm

from lfdbench import (Demonstration, EvalResult, Interval, MetricSpec, Options, Task,
                      mean_pointwise_error)


class ToySpiral(Task):
    """Stable linear spiral x' = A x, three demonstrations; variants by turning rate."""

    name = "toy_spiral"
    display_name = "Toy spiral"
    version = 1
    metrics = (
        MetricSpec("PathError", unit="m", headline=True, digits=".4f",
                   description="mean distance from each demonstration, m"),
        MetricSpec("EndDistance", unit="m", headline=True, digits=".4f"),
        MetricSpec("Reached", unit="", direction="higher", headline=True,
                   description="demonstrations whose rollout ends within goal_radius"),
    )
    param_constraints = {
        "turn": Options(["slow", "fast"]),
        "goal_radius": Interval(float, 0, None, closed="neither"),
    }
    table_note = "Toy task: positions in metres."

    def __init__(self, turn="slow", goal_radius=0.01):
        self.turn = turn
        self.goal_radius = goal_radius

    @property
    def variant(self):
        return self.turn

    @property
    def n_dims(self):
        return 2

    def load(self):
        w = 1.0 if self.turn == "slow" else 3.0
        A = np.array([[-1.0, -w], [w, -1.0]])
        t = np.linspace(0.0, 4.0, 200)
        self.demos_ = []
        for k, angle in enumerate((0.3, 2.4, 4.4)):
            x0 = np.array([np.cos(angle), np.sin(angle)])
            x = np.stack([expm(A * s) @ x0 for s in t])
            self.demos_.append(Demonstration(t=t, x=x, xdot=x @ A.T, name=f"spiral{k + 1}"))
        return self

    def fit_sets(self):
        return {"main": self.demos_}

    def evaluate(self, models, *, integrator=None, seed=0):
        model = models["main"]
        errors, ends, reached = [], [], 0
        for d in self.demos_:
            (traj,) = model.rollout(d.x[:1], d.t - d.t[0], integrator=integrator, bound=1e3)
            n = len(traj.x)
            held = np.vstack([traj.x, np.repeat(traj.x[-1:], len(d.t) - n, axis=0)])
            errors.append(mean_pointwise_error(d.x, held))
            ends.append(float(np.linalg.norm(held[-1])))
            reached += int(ends[-1] <= self.goal_radius)
        return EvalResult(metrics={"PathError": float(np.mean(errors)),
                                   "EndDistance": float(np.mean(ends)), "Reached": reached})
