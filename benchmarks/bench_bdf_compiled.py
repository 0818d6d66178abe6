"""CPU per BDF step: the compiled BDF (``lfdbench._bdf``) against scipy's BDF stepped by
``integrate._march``, on one window of Van der Pol (mu = 1000, stiff) for one start and for a
batch of 8.

Both run the same window (``_march(..., "BDF", jac=...)`` with numpy field and Jacobian;
``_bdf.run`` with the same as cfuncs), ``--repeats`` times, interleaved, after one untimed run
of each (the compiled kernel's load); medians of ``time.process_time``. The steps are
scipy's accepted steps (``_State.take_step`` calls); the compiled kernel makes the same
field and Jacobian calls (printed), so the same steps.

Usage::

    python benchmarks/bench_bdf_compiled.py [--repeats 7]

Prints a table; writes nothing.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from lfdbench import _bdf
from lfdbench.integrate import _march, _new_state, _State

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
# the test suite's Van der Pol field (compiled and numpy), written once
from test_bdf_compiled import vdp_c, vdp_jac_c, vdp_np  # noqa: E402


class _Counting(_State):
    steps = 0

    def take_step(self, *a, **k):
        self.steps += 1
        return super().take_step(*a, **k)


def run_scipy(mu, x0, t, tol):
    f, jac = vdp_np(mu)
    st = _new_state(t, x0, np.zeros(2), None, np.inf)
    st.__class__ = _Counting
    calls = [0]

    def fc(X):
        calls[0] += 1
        return f(X)
    rows = np.arange(len(x0))
    start = time.process_time()
    res = _march(fc, st, rows, t[0], x0, len(t) - 1, "BDF", 10 ** 9, tol, tol, jac)
    return time.process_time() - start, st.steps, calls[0], res is None


def run_compiled(mu, x0, t, tol):
    st = _new_state(t, x0, np.zeros(2), None, np.inf)
    k = len(x0)
    ints = np.zeros(2, np.int64)
    codes, code_t = np.zeros(k, np.int64), np.zeros((k, 2))
    start = time.process_time()
    res = _bdf.run(vdp_c, vdp_jac_c, np.array([mu]), ints, t, len(t) - 1, np.arange(k), t[0],
                   x0.copy(), 10 ** 9, tol, tol, np.zeros(2), -1.0, np.inf, st.xs, st.n_kept,
                   st.active, st.t_end, st.x_end, codes, code_t)
    return time.process_time() - start, int(ints[0]), res[0] == _bdf.GAVE_UP_NONE


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args()
    _bdf.warm_up()
    mu, tol = 1000.0, 1e-6
    t = np.linspace(0.0, 3000.0, 31)
    rng = np.random.default_rng(0)
    cases = {"1 start": np.array([[2.0, 0.0]]),
             "8 starts": np.column_stack([rng.uniform(-2.5, 2.5, 8), rng.uniform(-1, 1, 8)])}
    print(f"machine: {platform.machine()} {platform.processor() or ''} "
          f"{platform.python_implementation()} {platform.python_version()}")
    print("| batch | steps | field calls scipy / compiled | scipy ms/step | compiled ms/step "
          "| ratio |")
    print("|---|---:|---:|---:|---:|---:|")
    for name, x0 in cases.items():
        run_scipy(mu, x0, t, tol), run_compiled(mu, x0, t, tol)  # untimed
        ts, tc = [], []
        for _ in range(args.repeats):
            s_cpu, steps, s_calls, s_ok = run_scipy(mu, x0, t, tol)
            c_cpu, c_calls, c_ok = run_compiled(mu, x0, t, tol)
            ts.append(s_cpu)
            tc.append(c_cpu)
        s_med, c_med = statistics.median(ts), statistics.median(tc)
        print(f"| {name} | {steps} | {s_calls} / {c_calls} | {1e3 * s_med / steps:.4f} | "
              f"{1e3 * c_med / steps:.4f} | {s_med / c_med:.0f} |")


if __name__ == "__main__":
    main()
