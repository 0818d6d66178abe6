"""What the ``lasa_all`` sweep spends on GridDTWD, and the least an exact GridDTWD could cost.

GridDTWD (PROTOCOL.md) is, for each of a job's 16 grid rollouts (up to 30 T: ~30,000 samples
for a rollout that never reaches the goal), the smallest DTW distance to the 7
demonstrations (1,000 samples each). ``lfdbench.metrics.min_dtw_distance`` computes it
exactly with dtaidistance's C kernel, skipping the demonstrations whose lower bound already
loses and abandoning the others once they cannot win.

This script reads the rollouts a sweep saved (``rollouts.npz`` of every job of a sweep folder,
default ``results/lasa_all``) and times, per grid rollout, on this machine (CPU seconds):

- ``min_dtw``: ``min_dtw_distance`` as the task calls it (checked equal to the recorded
  ``details.grid[k].dtwd``);
- ``untested``: the same with the compiled early test of ``lfdbench._dtw`` switched off
  (every reference the bounds leave is computed by dtaidistance, abandoned past the best:
  the code before that test), alternated with ``min_dtw`` in the same process;
- ``oracle``: one DTW, of the winning pair only, told the answer in advance
  (``max_dist`` = the distance itself, plus 1e-9): what an exact method that somehow knew
  which demonstration wins, and by how much, would still pay with this kernel. Its pruning
  cannot skip much: the warping band of a slow rollout near a demonstration is wide.

It also prints the sweep's wall time from its manifest (``.lfdbench_sweep.json``) and the
job-seconds per method from the records, and writes ``results/benchmarks/lasa_floor.md`` (+
``.json``)::

    python benchmarks/bench_lasa_floor.py [--sweep results/lasa_all] [--methods vfp,cvfp]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from lfdbench import atomic_write_text

REPO = Path(__file__).resolve().parents[1]
#: issue #15's target for the whole sweep, wall seconds on 2 cores
TARGET_WALL_S = 240.0
#: slack on the oracle's max_dist: dtaidistance's sum and a recomputed one round differently
ORACLE_MARGIN = 1e-9


def _job_dtw(job: Path, demos_of) -> dict:
    """CPU seconds of the job's GridDTWD, as computed and with the oracle."""
    from lfdbench import metrics
    from lfdbench.metrics import dtw_distance, min_dtw_distance

    rec = json.loads((job / "run.json").read_text())
    demos = demos_of(rec["task"]["params"]["shape"])
    grid = (rec.get("details") or {}).get("grid") or []
    arrays = np.load(job / "rollouts.npz")
    spent = {"min_dtw": 0.0, "untested": 0.0, "oracle": 0.0, "samples": 0,
             "rollouts": len(grid), "mismatches": 0}
    with_test = metrics._exceeds
    for k, entry in enumerate(grid):
        a = arrays[f"grid/{k}/x"]
        c0 = time.process_time()
        value = min_dtw_distance(a, demos)
        c1 = time.process_time()
        spent["min_dtw"] += c1 - c0
        spent["samples"] += len(a)
        spent["mismatches"] += int(value != entry["dtwd"])
        metrics._exceeds = lambda *args: False
        try:
            c0 = time.process_time()
            untested = min_dtw_distance(a, demos)
            spent["untested"] += time.process_time() - c0
        finally:
            metrics._exceeds = with_test
        spent["mismatches"] += int(untested != value)
        if not np.isfinite(value):
            continue
        winner = _winner(a, demos, value)
        c0 = time.process_time()
        again = dtw_distance(a, demos[winner], max_dist=value * (1.0 + ORACLE_MARGIN))
        spent["oracle"] += time.process_time() - c0
        spent["mismatches"] += int(again != value)
    return {"method": rec["method"]["name"], "shape": rec["task"]["params"]["shape"],
            "status": rec.get("status"), "total_s": (rec.get("timings") or {}).get("total_s"),
            **spent}


def _winner(a, demos, value) -> int:
    """Which demonstration is at DTW distance ``value`` from ``a`` (tried in the order of their
    lower bounds, as ``min_dtw_distance`` does, so usually the first)."""
    from lfdbench.metrics import dtw_distance, dtw_lower_bound

    for k in np.argsort(dtw_lower_bound(a, demos), kind="stable"):
        if dtw_distance(a, demos[k], max_dist=value * (1.0 + ORACLE_MARGIN)) == value:
            return int(k)
    raise AssertionError("no demonstration is at the recorded distance")


def main(argv=None) -> int:
    from lfdbench import registry
    from lfdbench.records import machine_summary

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sweep", default=str(REPO / "results" / "lasa_all"))
    parser.add_argument("--methods", default=None, help="comma-separated (default: all)")
    parser.add_argument("--out", default=str(REPO / "results" / "benchmarks"))
    args = parser.parse_args(argv)
    sweep = Path(args.sweep)
    wanted = set(args.methods.split(",")) if args.methods else None
    cache = {}

    def demos_of(shape):
        if shape not in cache:
            task = registry.make("task", "lasa", {"shape": shape})
            task.load()
            cache[shape] = [d.x for d in task.demos_]
        return cache[shape]

    from lfdbench import _dtw

    _dtw.warm_up()  # its load (0.5 s in a fresh process) is the sweep worker's, not a job's
    load_before = os.getloadavg()[0]
    rows = []
    for job in sorted(p.parent for p in sweep.glob("*/run.json")):
        if not (job / "rollouts.npz").exists():
            continue
        method = json.loads((job / "run.json").read_text())["method"]["name"]
        if wanted and method not in wanted:
            continue
        rows.append(_job_dtw(job, demos_of))
        r = rows[-1]
        print(f"{r['method']:6s} {r['shape']:18s} min_dtw {r['min_dtw']:6.2f} s untested "
              f"{r['untested']:6.2f} s oracle {r['oracle']:6.2f} s", flush=True)
    manifest_path = sweep / ".lfdbench_sweep.json"
    manifest = json.loads(manifest_path.read_text()) if manifest_path.exists() else {}
    methods = list(dict.fromkeys(r["method"] for r in rows))
    per = {m: {key: sum(r[key] or 0 for r in rows if r["method"] == m)
               for key in ("total_s", "min_dtw", "untested", "oracle", "samples", "rollouts",
                           "mismatches")}
           for m in methods}
    total = {key: sum(p[key] for p in per.values()) for key in next(iter(per.values()), {})}
    machine = machine_summary(("numpy", "dtaidistance"))
    date = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    wall = manifest.get("wall_s")
    lines = [
        "# lasa_all: GridDTWD's share and its floor",
        "",
        f"Generated by `benchmarks/bench_lasa_floor.py` ({date}) from the rollouts saved in "
        f"`{sweep.relative_to(REPO) if sweep.is_relative_to(REPO) else sweep}`.",
        "",
        f"Machine: {machine['cpu']}, {machine['logical_cores']} logical cores; Python "
        f"{machine['python']}, numpy {machine['numpy']}, dtaidistance {machine['dtaidistance']}. "
        f"Load average (1 min) at the start: {load_before:.2f}. CPU seconds.",
        "",
        (f"The sweep: {manifest.get('n_jobs')} jobs, **{wall:.0f} s wall** "
         f"({wall / 60:.1f} min) with {manifest.get('workers')} workers, "
         f"{manifest.get('started')} to {manifest.get('finished')} (its manifest); target "
         f"{TARGET_WALL_S:.0f} s." if wall else "The sweep folder has no manifest."),
        "",
        "| method | job-seconds (records) | GridDTWD as computed | without the early test | "
        "oracle floor | grid samples | values equal |",
        "|---|---|---|---|---|---|---|",
    ]
    for m, p in list(per.items()) + [("**all**", total)]:
        lines.append(f"| {m} | {p['total_s']:.1f} | {p['min_dtw']:.1f} | {p['untested']:.1f} | "
                     f"{p['oracle']:.1f} | "
                     f"{p['samples']:,} | {'yes' if p['mismatches'] == 0 else 'NO'} |")
    if total:
        floor_wall = total["oracle"] / 2
        lines += [
            "",
            f"GridDTWD as computed is {total['min_dtw']:.0f} CPU s here "
            f"({total['min_dtw'] / max(total['untested'], 1e-9):.2f}x the "
            f"{total['untested']:.0f} s without the compiled early test, same values); told the "
            "answer, one DTW "
            f"per grid rollout still costs {total['oracle']:.0f} s "
            f"({total['oracle'] / max(total['min_dtw'], 1e-9):.2f}x), i.e. at least "
            f"{floor_wall:.0f} s of the sweep's wall on 2 workers for this metric alone, with "
            "this DTW kernel (C, ~3 ns per cell). The protocol fixes the metric (full 30 T "
            "grid rollouts, sampled at demonstration 1's time step), so fewer cells would "
            "change GridDTWD's values.",
            "",
        ]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "lasa_floor.md", "\n".join(lines))
    atomic_write_text(out / "lasa_floor.json", json.dumps(
        {"date": date, "machine": machine, "load_before": load_before, "manifest": manifest,
         "per_method": per, "total": total, "rows": rows}, indent=1, default=float))
    print("\n".join(lines))
    return 0 if total.get("mismatches", 0) == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
