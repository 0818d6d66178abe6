"""A method that misbehaves on request, for lfdbench's fault-tolerance tests."""

import os
import subprocess
import sys
import time

import numpy as np

from lfdbench import FitFailed, Interval, Method, Options


class ToyFaulty(Method):
    """Linear decay x' = -rate x that fails in the way ``mode`` says.

    Modes: ``ok`` (a working field), ``raise`` (fit raises RuntimeError),
    ``fitfailed`` (fit raises FitFailed("infeasible", ...)), ``nanfield`` (predict
    returns NaN), ``diverge`` (x' = +rate x^3), ``hang`` (fit sleeps
    ``hang_s``), ``crash`` (the process kills itself during fit), ``exit`` (fit calls
    ``sys.exit(0)``), ``spawn`` (fit starts ``sleep 300`` in a subprocess, writes its pid
    to ``$TOY_SPAWN_PIDFILE`` and hangs ``hang_s``), ``slow`` (fit appends a line to
    ``$TOY_FIT_LOG``, sleeps ``hang_s`` and succeeds), ``complex`` / ``string``
    (predict returns complex or string velocities).
    """

    name = "toy_faulty"
    version = "0.4.0"
    param_constraints = {
        "mode": Options(["ok", "raise", "fitfailed", "nanfield", "diverge", "hang", "crash",
                         "exit", "spawn", "slow", "complex", "string"]),
        "rate": Interval(float, 0, None, closed="neither"),
        "hang_s": Interval(float, 0, None),
    }
    reference = "none (test plugin)"

    def __init__(self, mode="ok", rate=1.0, hang_s=60.0):
        self.mode = mode
        self.rate = rate
        self.hang_s = hang_s

    def fit(self, demos):
        if self.mode == "raise":
            raise RuntimeError("deliberate failure in fit")
        if self.mode == "fitfailed":
            raise FitFailed("infeasible", "deliberately infeasible program", {"solver": "none"})
        if self.mode == "hang":
            time.sleep(float(self.hang_s))
        if self.mode == "crash":
            os.kill(os.getpid(), 9)
        if self.mode == "exit":
            sys.exit(0)
        if self.mode == "spawn":
            child = subprocess.Popen(["sleep", "300"])
            with open(os.environ["TOY_SPAWN_PIDFILE"], "w") as fh:
                fh.write(str(child.pid))
            time.sleep(float(self.hang_s))
        if self.mode == "slow":
            with open(os.environ["TOY_FIT_LOG"], "a") as fh:
                fh.write(f"{os.getpid()} rate={self.rate}\n")
            time.sleep(float(self.hang_s))
        self.rate_ = float(self.rate)
        self.fit_info_ = {"mode": self.mode}
        return self

    def predict(self, X):
        self._check_fitted()
        X = np.asarray(X, float)
        if self.mode == "nanfield":
            return np.full_like(X, np.nan)
        if self.mode == "diverge":
            return self.rate_ * X ** 3
        if self.mode == "complex":
            return (-self.rate_ * X).astype(complex)
        if self.mode == "string":
            return (-self.rate_ * X).astype(str)
        return -self.rate_ * X
