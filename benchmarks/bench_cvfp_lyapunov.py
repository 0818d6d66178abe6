"""Benchmark: CVF-P fit time with the decrease condition (``lyapunov``) against without it.

Run from the repository root::

    python benchmarks/bench_cvfp_lyapunov.py             # about a minute on 2 cores
    python benchmarks/bench_cvfp_lyapunov.py --repeats 1 --out /tmp/bench

For each shape, the same process fits today's program (``lyapunov=None``) and
the program with ``dV/dt <= -lyapunov_rate V`` for each choice of ``P``,
``repeats`` times each (a fresh estimator every time), and reports medians of
wall and process CPU time and their ratio to today's. The first fit of each
setting is made before timing (imports, caches: ``demonstrations`` imports
cvxpy for its SDP). Results go to ``results/benchmarks/cvfp_lyapunov.md``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from bench_cvfp import machine, measure

from lfdbench import atomic_write_text

REPO = Path(__file__).resolve().parents[1]
OUT = REPO / "results" / "benchmarks"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--shapes", default="Angle,Sshape,NShape,LShape")
    parser.add_argument("--choices", default="identity,demonstrations")
    parser.add_argument("--degree", type=int, default=5)
    parser.add_argument("--tau", type=float, default=0.1)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args(argv)
    from lfdbench.methods.polyfield import CVFP
    from lfdbench.tasks.lasa import LASA

    choices = [None, *args.choices.split(",")]
    load_start, started = os.getloadavg(), time.strftime("%Y-%m-%d %H:%M:%S")
    rows = []
    for shape in args.shapes.split(","):
        demos = LASA(shape=shape).load().fit_sets()["main"]
        base = None
        for choice in choices:
            def make(c=choice):
                return CVFP(degree=args.degree, tau=args.tau, lyapunov=c)

            make().fit(demos)  # warm imports and caches
            res = measure(make, demos, args.repeats)
            model = res.pop("_model")
            base = res if choice is None else base
            cert = model.fit_info_["certificate"]
            rows.append({"shape": shape, "choice": choice, **res,
                         "ratio_wall": res["wall_median_s"] / base["wall_median_s"],
                         "ratio_cpu": res["cpu_median_s"] / base["cpu_median_s"],
                         "verified": cert.get("verified")})
            print(f"{shape:10s} {choice} wall {res['wall_median_s']:.2f}s cpu "
                  f"{res['cpu_median_s']:.2f}s x{rows[-1]['ratio_cpu']:.2f} {res['status']}",
                  flush=True)
    load_end = os.getloadavg()
    mach = machine()
    lines = [
        "# CVF-P fit time: with the decrease condition against without it",
        "",
        f"Degree {args.degree}, tau {args.tau}, lyapunov_rate default, Clarabel defaults; "
        f"medians of {args.repeats} fits per row, in one process, started {started}. Machine: "
        f"{mach['cpu']} ({mach['logical_cores']} logical cores), Clarabel "
        f"{mach.get('clarabel')}. Load average {load_start[0]:.2f} at the start, "
        f"{load_end[0]:.2f} at the end (a shared machine inflates wall times; the ratios "
        "compare fits made side by side).",
        "",
        "| shape | lyapunov | wall s | CPU s | x today (wall) | x today (CPU) | iterations "
        "| PSD blocks | verified |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['shape']} | {r['choice'] or 'off (today)'} | {r['wall_median_s']:.3f} | "
            f"{r['cpu_median_s']:.3f} | {r['ratio_wall']:.2f} | {r['ratio_cpu']:.2f} | "
            f"{r['iterations']} | {r['psd_block_sizes']} | {r['verified']} |")
    args.out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out / "cvfp_lyapunov.md", "\n".join(lines) + "\n")
    print(f"wrote {args.out / 'cvfp_lyapunov.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
