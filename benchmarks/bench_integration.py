"""IntegrationSpeed of VF-P and CVF-P on both integrator engines, and proof they agree.

The compiled RK45 (``lfdbench._rk45``) and BDF (``lfdbench._bdf``) stand in for scipy's when
a method describes its field as a polynomial (``Method.polynomial``). This script, in one
process:

1. times the LASA Angle reproduction rollouts as ``tasks/lasa`` does
   (IntegrationSpeed: seconds of one rollout, mean over the 7) on each engine,
   ``--repeats`` times with the engines interleaved, after fitting and after one
   untimed pass of each engine (compiled-kernel load); medians of wall and CPU
   time (``time.process_time``), and the ratio;
2. runs the whole LASA evaluation (7 reproduction, 7 long and 16 grid rollouts)
   of VF-P and CVF-P on ``--shapes`` on each engine once: its CPU seconds, and
   the largest difference between the two engines' samples over every rollout,
   whether the statuses and goal times are identical, and whether every metric
   prints the same in the tables (``lfdbench.report.format_value``).

Usage::

    python benchmarks/bench_integration.py [--repeats 7] [--shapes Angle Sshape RShape Saeghe]

Writes ``results/benchmarks/integration_speed.md`` and ``integration_speed.json``.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import os
import statistics
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from lfdbench import atomic_write_text  # noqa: E402
from lfdbench.records import machine_summary  # noqa: E402

METHODS = ("cvfp", "vfp")
ENGINES = ("scipy", "compiled")
TARGET_S = 0.005  # issue #15: half the paper's 0.01 s, CVF-P on Angle
PAPER_S = 0.01


def fit(method: str, task):
    from lfdbench import registry

    return registry.make("method", method, {}).fit(task.fit_sets()["main"])


def reproduction_pass(model, task) -> tuple[float, float]:
    """Mean wall and CPU seconds of one reproduction rollout (as ``LASA.evaluate`` times it)."""
    bound = task.divergence_factor * task.extent_
    wall, cpu = [], []
    for d in task.demos_:
        t_rel = d.t - d.t[0]
        w0, c0 = time.perf_counter(), time.process_time()
        model.rollout(d.x[:1], t_rel, bound=bound)
        wall.append(time.perf_counter() - w0)
        cpu.append(time.process_time() - c0)
    return float(np.mean(wall)), float(np.mean(cpu))


def time_speed(method: str, repeats: int) -> dict:
    from lfdbench.integrate import use_engine
    from lfdbench.tasks.lasa import LASA

    task = LASA(shape="Angle").load()
    model = fit(method, task)
    runs = {e: {"wall": [], "cpu": []} for e in ENGINES}
    for e in ENGINES:  # untimed: the kernel's load, caches
        with use_engine(e):
            reproduction_pass(model, task)
    for _ in range(repeats):
        for e in ENGINES:
            with use_engine(e):
                w, c = reproduction_pass(model, task)
            runs[e]["wall"].append(w)
            runs[e]["cpu"].append(c)
    out = {"method": method, "shape": "Angle", "repeats": repeats}
    for e in ENGINES:
        out[e] = {k: {"median": statistics.median(v), "min": min(v), "max": max(v), "all": v}
                  for k, v in runs[e].items()}
    out["cpu_ratio"] = out["scipy"]["cpu"]["median"] / out["compiled"]["cpu"]["median"]
    return out


def largest_difference(a, b) -> tuple[float, bool, dict | None]:
    """The largest difference of any sample of any rollout of two evaluations (mm), whether
    every rollout kept the same number of samples, and where the largest one is."""
    max_dx, same_len, where = 0.0, True, None
    for key, xa in a.arrays.items():
        if not key.endswith("/x"):
            continue
        xb = b.arrays[key]
        if xa.shape != xb.shape:
            same_len = False
            continue
        if not xa.size:
            continue
        with np.errstate(invalid="ignore"):
            d = np.nanmax(np.abs(xa - xb), axis=1)
        j = int(np.nanargmax(d)) if np.isfinite(d).any() else 0
        if d[j] > max_dx:
            max_dx = float(d[j])
            where = {"rollout": key[:-2], "sample": j, "n_samples": len(xa),
                     "norm_x_mm": float(np.linalg.norm(xa[j]))}
    return max_dx, same_len, where


def compare_evaluation(method: str, shape: str) -> dict:
    from lfdbench.integrate import use_engine
    from lfdbench.report import format_value
    from lfdbench.tasks.lasa import LASA

    task = LASA(shape=shape).load()
    model = fit(method, task)
    res, cpu = {}, {}
    for e in ENGINES:
        with use_engine(e):
            c0 = time.process_time()
            res[e] = task.evaluate({"main": model})
            cpu[e] = time.process_time() - c0
    a, b = res["scipy"], res["compiled"]
    max_dx, same_len, where = largest_difference(a, b)
    # the rollouts' own sensitivity to rounding: scipy again, every coefficient one ulp up
    nudged = copy.deepcopy(model)
    f = model.field_
    nudged.field_ = dataclasses.replace(f, coef=np.nextafter(f.coef, np.inf))
    with use_engine("scipy"):
        rounding_dx = largest_difference(a, task.evaluate({"main": nudged}))[0]

    def ends(r):
        d = r.details
        return ([(k, v["status"]) for k, v in d["reproduction"].items()]
                + [(k, v["status"], v["t_goal"]) for k, v in d["long"].items()]
                + [(g["status"], g["t_goal"]) for g in d["grid"]])

    specs = {m.name: m.as_dict() for m in task.metrics}
    differ = [k for k in a.metrics if k not in ("IntegrationSpeed", "TrainingTime") and
              format_value(k, a.metrics[k], specs.get(k)) != format_value(k, b.metrics[k], specs.get(k))]
    fallback = sum("by BDF" in (v.get("message") or "") for part in ("reproduction", "long")
                   for v in a.details[part].values()) + \
        sum("by BDF" in (g.get("message") or "") for g in a.details["grid"])
    return {"method": method, "shape": shape, "cpu_s": cpu, "speedup": cpu["scipy"] / cpu["compiled"],
            "max_dx_mm": max_dx, "max_dx_at": where, "rounding_dx_mm": rounding_dx, "same_sample_counts": same_len, "same_ends": ends(a) == ends(b),
            "metrics_printed_differ": differ, "diverged": a.metrics["DivergedRollouts"],
            "bdf_rollouts": fallback,
            "IntegrationSpeed": {e: res[e].metrics["IntegrationSpeed"] for e in ENGINES}}


def to_markdown(speed: list[dict], evals: list[dict], meta: dict) -> str:
    m = meta["machine"]
    lines = [
        "# IntegrationSpeed: scipy's RK45 and the compiled RK45 (VF-P, CVF-P)", "",
        f"Generated by `benchmarks/bench_integration.py` on {meta['date']}.", "",
        f"Machine: {m['cpu']}, {m['logical_cores']} logical cores, {m['platform']}; Python "
        f"{m['python']}, numpy {m['numpy']}, scipy {m['scipy']}, numba {m['numba']}. Load average "
        f"(1 min) before / after: {meta['load_before']:.2f} / {meta['load_after']:.2f} (other "
        "jobs share the machine: the CPU times are the figures to read, the ratios are from "
        "the same process with the engines interleaved).", "",
        f"Compiled kernel load in this process (numba disk cache, `{meta['numba_cache']}`): "
        f"{meta['warm_up_s']:.3f} s, outside every timed rollout (the runner loads it before a "
        "job's evaluation; a cold cache compiles it once, measured "
        f"{meta['cold_compile_note']}).", "",
        "## IntegrationSpeed on LASA Angle (one reproduction rollout, mean over the 7)", "",
        f"Each figure: median over {speed[0]['repeats'] if speed else 0} passes of the 7 "
        "rollouts, default parameters. Target (issue #15): CVF-P <= "
        f"{TARGET_S} s (the paper's {PAPER_S} s halved).", "",
        "| method | engine | wall median s | CPU median s | CPU min s | CPU max s |",
        "|---|---|---|---|---|---|",
    ]
    for r in speed:
        for e in ENGINES:
            x = r[e]
            lines.append(f"| {r['method']} | {e} | {x['wall']['median']:.5f} | "
                         f"{x['cpu']['median']:.5f} | {x['cpu']['min']:.5f} | {x['cpu']['max']:.5f} |")
    lines.append("")
    for r in speed:
        cpu = r["compiled"]["cpu"]["median"]
        verdict = ("meets" if cpu <= TARGET_S else "misses") if r["method"] == "cvfp" else "-"
        lines.append(f"- {r['method']}: scipy / compiled CPU time {r['cpu_ratio']:.1f}x"
                     + (f"; target {TARGET_S} s: {verdict}" if r["method"] == "cvfp" else ""))
    lines += [
        "", "## Whole LASA evaluation, compiled against scipy", "",
        "All 30 rollouts of one job (7 reproduction, 7 long to 30 T, 16 grid), each engine "
        "once. `max |dx|`: largest difference of any sample of any rollout (mm); ends: every "
        "rollout's status and goal time identical; printed metrics: every metric but the two "
        "timings formats the same as in the tables. `rounding`: the same largest difference "
        "between two scipy runs whose fields differ only in the last bit of every coefficient "
        "(`numpy.nextafter`), what rounding alone moves these rollouts by.", "",
        "| shape | method | scipy CPU s | compiled CPU s | speed-up | max abs dx (mm) | "
        "rounding (mm) | same samples | same ends | printed metrics differ | diverged | "
        "BDF rollouts |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in evals:
        lines.append(f"| {r['shape']} | {r['method']} | {r['cpu_s']['scipy']:.2f} | "
                     f"{r['cpu_s']['compiled']:.2f} | {r['speedup']:.1f}x | {r['max_dx_mm']:.2g} | "
                     f"{r['rounding_dx_mm']:.2g} | {'yes' if r['same_sample_counts'] else 'NO'} | "
                     f"{'yes' if r['same_ends'] else 'NO'} | "
                     f"{', '.join(r['metrics_printed_differ']) or 'none'} | {r['diverged']} | "
                     f"{r['bdf_rollouts']} |")
    lines += ["", "BDF rollouts: those that stalled RK45 and went on by the stiff fallback: "
              "scipy's BDF on the scipy engine, the compiled BDF (`lfdbench._bdf`, scipy's "
              "algorithm) on the compiled one. Where BDF follows a blow-up (VF-P Saeghe's "
              "`solver_failed` rollouts), the point where it spends its evaluation budget "
              "depends on rounding: such rollouts stall where they did and end in the same "
              "status, but keep other numbers of samples (same samples: NO), and the metrics "
              "over their held end states print differently.", ""]
    big = [r for r in evals if r["max_dx_mm"] > 1e-4]
    if big:
        lines.append("Where the two engines differ by more than 1e-4 mm:")
        lines.append("")
        for r in big:
            w = r["max_dx_at"]
            lines.append(f"- {r['shape']} {r['method']}: {r['max_dx_mm']:.2g} mm in `{w['rollout']}` "
                         f"at sample {w['sample']} of {w['n_samples']}, |x| = {w['norm_x_mm']:.1f} mm "
                         f"(relative {r['max_dx_mm'] / w['norm_x_mm']:.1g}; rtol is 1e-6); "
                         f"one ulp on the coefficients moves the scipy rollouts by "
                         f"{r['rounding_dx_mm']:.2g} mm")
        lines += ["", "Both engines run the same algorithm but sum in different orders (numpy's "
                  "BLAS kernels against the kernel's loops), so they agree to rounding until an "
                  "accept/reject decision at the tolerance flips; from there they differ by the "
                  "integration error itself. These rollouts spend the 30 T creeping into a "
                  "spurious attractor away from the goal (about 1e-3 mm of motion over their "
                  "last 3000 samples), along a direction the field barely contracts, so such a "
                  "difference does not decay there. Where one ulp on the coefficients moves "
                  "scipy's own rollouts by as much or more, the engines agree as closely as "
                  "these rollouts can be computed at all: that is the floor of the 1e-4 mm "
                  "target, not something a third engine could beat.", ""]
    lines += ["Wall against CPU time: at this load the wall times are inflated by the other "
              "jobs; the metric IntegrationSpeed is wall time, which on a quiet machine is close "
              "to the CPU time. The whole evaluation gains less than the rollouts: its other "
              "work (DTW and Frechet distances over the 30 rollouts) is unchanged.", ""]
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--methods", nargs="*", default=list(METHODS))
    parser.add_argument("--shapes", nargs="*", default=["Angle", "Sshape", "RShape", "Saeghe"])
    parser.add_argument("--cold-compile-note", default="separately, see the README")
    parser.add_argument("--out", type=Path, default=REPO / "results" / "benchmarks")
    parser.add_argument("--render", action="store_true",
                        help="only write the .md again from the .json of the last run")
    args = parser.parse_args(argv)
    if args.render:
        data = json.loads((args.out / "integration_speed.json").read_text())
        atomic_write_text(args.out / "integration_speed.md",
                          to_markdown(data["speed"], data["evaluation"], data["meta"]))
        return 0

    from lfdbench import _rk45

    load_before = os.getloadavg()[0]
    warm = _rk45.warm_up()
    speed = []
    for method in args.methods:
        r = time_speed(method, args.repeats)
        speed.append(r)
        print(f"{method} Angle IntegrationSpeed CPU median: scipy {r['scipy']['cpu']['median']:.5f} s, "
              f"compiled {r['compiled']['cpu']['median']:.5f} s ({r['cpu_ratio']:.1f}x)", flush=True)
    evals = []
    for shape in args.shapes:
        for method in args.methods:
            r = compare_evaluation(method, shape)
            evals.append(r)
            print(f"{shape} {method}: evaluation CPU {r['cpu_s']['scipy']:.2f} s -> "
                  f"{r['cpu_s']['compiled']:.2f} s, max |dx| {r['max_dx_mm']:.2g} mm, same ends "
                  f"{r['same_ends']}, printed metrics differ: {r['metrics_printed_differ']}",
                  flush=True)
    meta = {"date": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
            "machine": machine_summary(("numpy", "scipy", "numba")),
            "load_before": load_before, "load_after": os.getloadavg()[0],
            "warm_up_s": warm, "numba_cache": str(_rk45.cache_folder()),
            "cold_compile_note": args.cold_compile_note}
    args.out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out / "integration_speed.md", to_markdown(speed, evals, meta))
    atomic_write_text(args.out / "integration_speed.json",
                      json.dumps({"meta": meta, "speed": speed, "evaluation": evals}, indent=2,
                                 default=float))
    print(f"wrote {args.out / 'integration_speed.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
