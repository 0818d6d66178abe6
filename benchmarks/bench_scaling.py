"""Benchmark: how CVF-P's fit time and solver iterations grow with degree, demonstrations, dimension.

Run from the repository root (about a minute; ``--repeats 1`` for a quick look)::

    python benchmarks/bench_scaling.py

Three sweeps, each a fresh estimator per fit, process CPU medians:

1. degree d = 2..8 on LASA Angle (4 training demonstrations, tau 1);
2. number of demonstrations k = 1..7 on LASA Angle (its first k demonstrations, degree 5);
3. dimension n = 2..7 on the smooth synthetic joint reaches of ``bench_cvfp.joint_demos``
   (3 demonstrations, degree 2, tau 0.1; degree 3 for n <= 5).

For each sweep the exponent ``b`` of ``time ~ a x^b`` is fitted by least squares on
``log time`` against ``log x`` (and against the number of field coefficients), likewise for
the solver's iterations. Writes ``results/benchmarks/scaling.md``, ``scaling.json`` and
``scaling.png`` (atomically).
"""

from __future__ import annotations

import argparse
import io
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))
OUT = REPO / "results" / "benchmarks"
COMMAND = "python benchmarks/bench_scaling.py"


def exponent(x, y) -> float | None:
    """Slope of ``log y`` on ``log x`` by least squares (None with fewer than 2 usable points)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = (x > 0) & (y > 0) & np.isfinite(y)
    if ok.sum() < 2 or np.unique(x[ok]).size < 2:  # x constant along the sweep: no exponent
        return None
    return float(np.polyfit(np.log(x[ok]), np.log(y[ok]), 1)[0])


def sweep(name, xs, make, repeats):
    from bench_cvfp import measure

    rows = []
    for x in xs:
        model_factory, demos = make(x)
        res = measure(model_factory, demos, repeats)
        res.pop("_model")
        row = {"sweep": name, "x": x, "n_dims": demos[0].n_dims, "n_demos": len(demos), **{
            k: res[k] for k in ("cpu_median_s", "wall_median_s", "iterations", "n_coefficients",
                                "n_pieces", "n_psd_blocks", "psd_block_sizes", "status",
                                "verified", "solver_solve_median_s", "certificate_median_s")}}
        rows.append(row)
        print(f"{name:10s} x={x:<3} cpu {row['cpu_median_s']:.3f}s it {row['iterations']} "
              f"coef {row['n_coefficients']} {row['status']} verified {row['verified']}",
              flush=True)
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args(argv)
    os.environ.setdefault("MPLBACKEND", "Agg")
    from bench_cvfp import joint_demos, machine

    from lfdbench import atomic_write_bytes, atomic_write_text
    from lfdbench.methods.polyfield import CVFP
    from lfdbench.tasks.lasa import LASA

    task = LASA(shape="Angle").load()
    train = task.fit_sets()["main"]
    CVFP().fit(train)  # imports and caches outside the timings
    load_start, started = os.getloadavg(), time.strftime("%Y-%m-%d %H:%M:%S")
    r = args.repeats
    rows = []
    rows += sweep("degree", range(2, 9), lambda d: (lambda: CVFP(degree=d), train), r)
    rows += sweep("demos", range(1, len(task.demos_) + 1),
                  lambda k: (CVFP, task.demos_[:k]), r)
    rows += sweep("dimension", range(2, 8),
                  lambda n: (lambda: CVFP(degree=2, tau=0.1), joint_demos(n_dims=n)), r)
    rows += sweep("dimension-d3", range(2, 6),
                  lambda n: (lambda: CVFP(degree=3, tau=0.1), joint_demos(n_dims=n)), r)
    load_end = os.getloadavg()
    fits = {}
    for name in ("degree", "demos", "dimension", "dimension-d3"):
        sub = [row for row in rows if row["sweep"] == name]
        xs = [row["x"] for row in sub]
        fits[name] = {
            "cpu_vs_x": exponent(xs, [row["cpu_median_s"] for row in sub]),
            "iterations_vs_x": exponent(xs, [row["iterations"] for row in sub]),
            # the size that the sweep moves: coefficients with d and n, pieces with k
            "cpu_vs_coefficients": None if name == "demos" else exponent(
                [row["n_coefficients"] for row in sub], [row["cpu_median_s"] for row in sub]),
            "cpu_vs_pieces": None if name != "demos" else exponent(
                [row["n_pieces"] for row in sub], [row["cpu_median_s"] for row in sub]),
        }
    mach = machine()
    args.out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out / "scaling.json", json.dumps(
        {"command": COMMAND, "started": started, "machine": mach, "load_start": load_start,
         "load_end": load_end, "repeats": r, "rows": rows, "exponents": fits},
        indent=1, default=str) + "\n")
    atomic_write_bytes(args.out / "scaling.png", _plot(rows, fits))
    _write_markdown(args.out / "scaling.md", rows, fits, mach, started, load_start, load_end, r)
    print(f"wrote {args.out / 'scaling.md'}, .json, .png")
    return 0


def _plot(rows, fits) -> bytes:
    import matplotlib.pyplot as plt

    panels = [("degree", "field degree d (Angle, 4 demos)"),
              ("demos", "demonstrations k (Angle, d = 5)"),
              ("dimension", "dimension n (synthetic joints, d = 2; dashed d = 3)")]
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    for ax, (name, label) in zip(axes, panels):
        for sweep_name, style in ((name, "-o"), (name + "-d3", "--s")):
            sub = [row for row in rows if row["sweep"] == sweep_name]
            if not sub:
                continue
            xs = [row["x"] for row in sub]
            b = fits[sweep_name]["cpu_vs_x"]
            ax.loglog(xs, [row["cpu_median_s"] for row in sub], style, color="C0",
                      label=f"CPU s ({sweep_name}: x^{b:.2f})")
            ax2 = ax.twinx() if sweep_name == name else ax2
            ax2.loglog(xs, [row["iterations"] for row in sub], style, color="C1", alpha=0.7,
                       label=f"iterations ({sweep_name})")
        ticks = sorted({row["x"] for row in rows if row["sweep"] in (name, name + "-d3")})
        ax.set_xticks(ticks, [str(t) for t in ticks])
        ax.minorticks_off()
        ax.set_xlabel(label)
        ax.set_ylabel("fit CPU s (median)", color="C0")
        ax2.set_ylabel("solver iterations", color="C1")
        ax.legend(loc="upper left", fontsize=7)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return buf.getvalue()


def _write_markdown(path, rows, fits, mach, started, load_start, load_end, repeats):
    from lfdbench import atomic_write_text

    def f(v, d=3):
        return "-" if v is None else (f"{v:.{d}g}" if isinstance(v, float) else str(v))

    lines = [
        "# CVF-P: fit time and solver iterations against degree, demonstrations, dimension",
        "",
        f"Regenerate with one command: `{COMMAND}` (this page, `scaling.json`, `scaling.png`). "
        f"Run {started}.",
        "",
        f"Machine: {mach['cpu']}, {mach['logical_cores']} logical CPUs, {mach['platform']}; "
        f"Python {mach['python']}, numpy {mach['numpy']}, Clarabel {mach['clarabel']}. Load "
        f"average at start {', '.join(f'{v:.1f}' for v in load_start)}, at end "
        f"{', '.join(f'{v:.1f}' for v in load_end)} (2 cores shared: CPU times, medians of "
        f"{repeats} fits, each a fresh estimator; CPU time on a busy machine is inflated too, "
        "so read the exponents, not the absolute values).",
        "",
        "![scaling](scaling.png)",
        "",
        "Fitted exponents b of `y ~ a x^b` (least squares on log-log):",
        "",
        "| sweep | x | CPU vs x | iterations vs x | CPU vs field coefficients | CPU vs path pieces |",
        "|---|---|---|---|---|---|",
    ]
    labels = {"degree": "degree d = 2..8 (Angle, 4 demos, tau 1)",
              "demos": "demonstrations k = 1..7 (Angle, d = 5, tau 1)",
              "dimension": "dimension n = 2..7 (synthetic joints, 3 demos, d = 2, tau 0.1)",
              "dimension-d3": "dimension n = 2..5 (synthetic joints, 3 demos, d = 3, tau 0.1)"}
    for name, fit in fits.items():
        lines.append(f"| {name} | {labels[name]} | {f(fit['cpu_vs_x'])} | "
                     f"{f(fit['iterations_vs_x'])} | {f(fit['cpu_vs_coefficients'])} | "
                     f"{f(fit['cpu_vs_pieces'])} |")
    lines += ["", "| sweep | x | n | demos | coefficients | pieces | PSD blocks | iterations | "
              "CPU s | solver s (wall) | certificate s (wall) | status | verified |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for row in rows:
        lines.append("| " + " | ".join(f(row[k]) for k in (
            "sweep", "x", "n_dims", "n_demos", "n_coefficients", "n_pieces", "psd_block_sizes",
            "iterations", "cpu_median_s", "solver_solve_median_s", "certificate_median_s",
            "status", "verified")) + " |")
    lines += [
        "",
        "Reading: the program has one SOS constraint per linear path piece (pieces grow with "
        "the demonstrations: the demos sweep is the pieces sweep), Gram blocks of side (m + 1) n "
        "with m about (d - 1) / 2 on linear pieces, and n x (number of monomials) field coefficients, which every "
        "piece's equalities couple: in 2-D the time follows the number of PSD blocks and their "
        "size (Clarabel's per-cone work each iteration); in 7-D the dense coupling of the "
        "coefficients in the interior-point KKT system dominates. Degree 2 on linear pieces "
        "uses the vertex form (one n x n block per path vertex, no equalities).",
    ]
    atomic_write_text(path, "\n".join(lines) + "\n")


if __name__ == "__main__":
    raise SystemExit(main())
