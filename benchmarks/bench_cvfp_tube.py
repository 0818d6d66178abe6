"""Benchmark: CVF-P fit time with a certified tube (``tube_radius``) against the curve program.

Run from the repository root::

    python benchmarks/bench_cvfp_tube.py             # about five minutes on 2 cores
    python benchmarks/bench_cvfp_tube.py --repeats 1 --out /tmp/bench

For each shape, the same process fits the curve program (``tube_radius=None``)
and the tube program at each radius, ``repeats`` times each (a fresh estimator
every time), and reports medians of wall and process CPU time, their ratio to
the curve program's, the SDP size and the certified, Proposition 1 and
empirical radii. Results go to ``results/benchmarks/cvfp_tube.md``.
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
    parser.add_argument("--radii", default="0,2")
    parser.add_argument("--degree", type=int, default=5)
    parser.add_argument("--tau", type=float, default=0.1)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args(argv)
    from lfdbench.methods.polyfield import CVFP
    from lfdbench.tasks.lasa import LASA

    radii = [float(r) for r in args.radii.split(",")]
    load_start, started = os.getloadavg(), time.strftime("%Y-%m-%d %H:%M:%S")
    rows = []
    for shape in args.shapes.split(","):
        demos = LASA(shape=shape).load().fit_sets()["main"]
        CVFP(degree=args.degree, tau=args.tau).fit(demos)  # warm imports and caches
        base = None
        for radius in [None, *radii]:
            res = measure(lambda r=radius: CVFP(degree=args.degree, tau=args.tau, tube_radius=r),
                          demos, args.repeats)
            model = res.pop("_model")
            cert = model.fit_info_["certificate"]
            base = res if radius is None else base
            rows.append({"shape": shape, "radius": radius, **res,
                         "ratio_wall": res["wall_median_s"] / base["wall_median_s"],
                         "ratio_cpu": res["cpu_median_s"] / base["cpu_median_s"],
                         "certified_radius": (cert.get("tube_certified") or {}).get("radius")})
            print(f"{shape:10s} r={radius} wall {res['wall_median_s']:.2f}s cpu "
                  f"{res['cpu_median_s']:.2f}s x{rows[-1]['ratio_cpu']:.1f} {res['status']}",
                  flush=True)
    load_end = os.getloadavg()
    mach = machine()
    lines = [
        "# CVF-P fit time: tube program against the curve program",
        "",
        f"Degree {args.degree}, tau {args.tau}, Clarabel defaults; medians of {args.repeats} "
        f"fits per row, in one process, started {started}. Machine: {mach['cpu']} "
        f"({mach['logical_cores']} logical cores), Clarabel {mach.get('clarabel')}. Load average "
        f"{load_start[0]:.2f} at the start, {load_end[0]:.2f} at the end (a shared machine "
        "inflates wall times; the ratios compare fits made side by side).",
        "",
        "| shape | tube radius (mm) | wall s | CPU s | x curve (CPU) | iterations | PSD blocks "
        "| verified | certified rate | certified radius | Prop. 1 radius | empirical radius |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        def f(v, spec):
            return "-" if v is None else format(v, spec)
        lines.append(
            f"| {r['shape']} | {'curve' if r['radius'] is None else r['radius']} | "
            f"{r['wall_median_s']:.2f} | {r['cpu_median_s']:.2f} | {r['ratio_cpu']:.1f} | "
            f"{r['iterations']} | {r['psd_block_sizes']} | {r['verified']} | "
            f"{f(r['certified_rate'], '.4f')} | {f(r['certified_radius'], 'g')} | "
            f"{f(r['prop1_radius'], '.4f')} | {f(r['empirical_radius'], '.3f')} |")
    args.out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out / "cvfp_tube.md", "\n".join(lines) + "\n")
    print(f"wrote {args.out / 'cvfp_tube.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
