"""Per-job CPU of the nine ``lasa_modern`` methods on a 3-shape slice, and the projected sweep wall.

Each job runs as a sweep worker runs it (``bench_lasa_sweep.run_one``: a forked child with
its time limit, figures on, every output written), one at a time, ``force`` on, in a
temporary folder. The neural plugins keep their persistent XLA compilation cache in
``$LFDBENCH_CACHE``; ``run`` points it at a fresh empty folder so that the first jobs pay
the compiles as the first jobs of a real sweep do (``--cache DIR`` keeps one instead).

Two steps, because "before" is another checkout::

    python benchmarks/bench_lasa_modern.py run --label before --json /tmp/before.json
    python benchmarks/bench_lasa_modern.py run --label after --seeds 0,1 --json /tmp/after.json
    # (or only the methods a change touches, e.g. --methods nnbc,sdsef,sdd: compare takes
    # the others' jobs from the before run)
    python benchmarks/bench_lasa_modern.py compare /tmp/before.json /tmp/after.json

``run`` goes method by method, seed by seed, shape by shape: the order of Hydra's sweep of
``conf/experiment/lasa_modern.yaml`` (``method``, then ``seed``, then ``task.shape``).
``compare`` writes ``results/benchmarks/lasa_modern_projection.md`` (+ ``.json``).

Projection (stated on the page): the full sweep is 30 shapes x (seeds 0, 1, 2 for seds, clfdm,
lpvds, nnbc, sdsef, sdd; seed 0 for vfp, cvfp, dmp) = 630 jobs. A method's job-CPU is its
median per-job CPU on the slice times its job count; where the slice has a seed-1 run (the
training program compiled at seed 0 for the same shape is then in the cache, as it is for
seeds 1 and 2 of the real sweep), seed 0 counts for one job of three and seed 1 for two.
Wall on 2 cores = summed job-CPU / 2: two workers that are never idle, the parent's own CPU
(Hydra, the report) left out, and cores not shared with other work.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_lasa_sweep import STAGES, _same_metrics, run_one  # noqa: E402
from lfdbench import atomic_write_text

REPO = Path(__file__).resolve().parents[1]
SLICE = ["Angle", "Sshape", "heee"]
SEEDED = ["seds", "clfdm", "lpvds", "nnbc", "sdsef", "sdd"]
UNSEEDED = ["vfp", "cvfp", "dmp"]
N_SHAPES, N_SEEDS = 30, 3


def cmd_run(args) -> int:
    from lfdbench.records import git_commit, machine_summary

    shapes = args.shapes.split(",")
    methods = args.methods.split(",")
    seeds = [int(s) for s in args.seeds.split(",")]
    cache = Path(args.cache) if args.cache else Path(tempfile.mkdtemp(prefix="lfdbench_cache_"))
    os.environ["LFDBENCH_CACHE"] = str(cache)
    rows = []
    load_before = os.getloadavg()[0]
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="bench_lasa_modern_") as tmp:
        folder = Path(args.keep) if args.keep else Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        for method in methods:
            for seed in (seeds if method in SEEDED else seeds[:1]):
                for shape in shapes:
                    row = run_one(method, shape, folder, seed=seed)
                    training = ((row.get("fit_info") or {}).get("main") or {}).get("training") or {}
                    row["compilation_cache"] = training.get("compilation_cache")
                    row["seconds_compile"] = training.get("seconds_compile")
                    rows.append(row)
                    print(f"{args.label}: {method:6s} seed {seed} {shape:8s} {row['status']:7s} "
                          f"cpu {row['cpu']:6.2f} s wall {row['wall']:6.2f} s "
                          f"cache {row['compilation_cache']}", flush=True)
    meta = {"label": args.label, "date": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
            "machine": machine_summary(("numpy", "scipy", "jax", "jaxlib")),
            "load_before": load_before, "load_after": os.getloadavg()[0],
            "wall_total": time.perf_counter() - t0, "git": git_commit(), "shapes": shapes,
            "methods": methods, "seeds": seeds, "cache": str(cache)}
    atomic_write_text(Path(args.json), json.dumps({"meta": meta, "rows": rows}, indent=1, default=float))
    print(f"wrote {args.json}")
    return 0


def _median(rows, key="cpu"):
    vals = [r[key] for r in rows if r.get(key) is not None]
    return statistics.median(vals) if vals else float("nan")


def _mean(rows, key="cpu"):
    vals = [r[key] for r in rows if r.get(key) is not None]
    return statistics.fmean(vals) if vals else float("nan")


def project(rows: list[dict]) -> dict:
    """Per method: median job CPU at seed 0 and (if run) seed 1, and the projected job-CPU."""
    out = {}
    for method in dict.fromkeys(r["method"] for r in rows):
        mine = [r for r in rows if r["method"] == method]
        first = [r for r in mine if r.get("seed") in (0, None)]
        later = [r for r in mine if r.get("seed") not in (0, None)]
        m0 = _median(first)
        m1 = _median(later) if later else m0
        a0 = _mean(first)
        a1 = _mean(later) if later else a0
        if method in SEEDED:
            job_cpu = N_SHAPES * (m0 + (N_SEEDS - 1) * m1)
            job_cpu_mean = N_SHAPES * (a0 + (N_SEEDS - 1) * a1)
            n_jobs = N_SHAPES * N_SEEDS
        else:
            job_cpu, job_cpu_mean, n_jobs = N_SHAPES * m0, N_SHAPES * a0, N_SHAPES
        stages = {s: _median(first, s) for s in STAGES}
        out[method] = {"median_seed0": m0, "median_later": m1 if later else None,
                       "n_jobs": n_jobs, "job_cpu": job_cpu, "job_cpu_mean": job_cpu_mean,
                       "stages_seed0": stages,
                       "statuses": sorted({r["status"] for r in mine}),
                       "cache": [r.get("compilation_cache") for r in mine],
                       "compile_s": [r.get("seconds_compile") for r in mine]}
    return out


def _fmt(x):
    return "-" if x is None or x != x else f"{x:.1f}"


def cmd_compare(args) -> int:
    before = json.loads(Path(args.before).read_text())
    after = json.loads(Path(args.after).read_text())
    # a method the "after" run left out (its code did not change) keeps its "before" jobs
    timed_after = set(after["meta"]["methods"])
    reused = [m for m in before["meta"]["methods"] if m not in timed_after]
    after_rows = after["rows"] + [r for r in before["rows"] if r["method"] in reused]
    pb, pa = project(before["rows"]), project(after_rows)
    mb, ma = before["meta"], after["meta"]
    tb = sum(p["job_cpu"] for p in pb.values())
    ta = sum(p["job_cpu"] for p in pa.values())
    tb_mean = sum(p["job_cpu_mean"] for p in pb.values())
    ta_mean = sum(p["job_cpu_mean"] for p in pa.values())
    mach = ma["machine"]
    lines = [
        "# lasa_modern: per-job CPU on a 3-shape slice and the projected sweep wall on 2 cores",
        "",
        f"Generated by `benchmarks/bench_lasa_modern.py` ({ma['date']}).",
        "",
        f"Machine: {mach['cpu']}, {mach['logical_cores']} logical cores, {mach['platform']}; "
        f"Python {mach['python']}, numpy {mach['numpy']}, scipy {mach['scipy']}, jax "
        f"{mach['jax']}, jaxlib {mach['jaxlib']}.",
        f"SHARED machine (four other agents at work): load average (1 min) before / after: "
        f"{mb['load_before']:.2f} / {mb['load_after']:.2f} (before), {ma['load_before']:.2f} / "
        f"{ma['load_after']:.2f} (after). Wall times are inflated by the other processes; "
        "child CPU seconds (user + system of the job process) are the figure used.",
        "",
        f"Slice: {', '.join(ma['shapes'])} x the nine methods, each job as a sweep worker runs it "
        f"(forked child, figures on), one at a time. Before: "
        f"{(mb.get('git') or {}).get('commit', '?')[:10]}, seeds {mb['seeds']}; after: "
        f"{(ma.get('git') or {}).get('commit', '?')[:10]}"
        f"{' (with uncommitted changes)' if (ma.get('git') or {}).get('dirty') else ''}, seeds "
        f"{ma['seeds']}, starting from an empty compilation cache.",
        "",
        *([f"After reuses the before jobs of {', '.join(reused)} (code unchanged by this "
             "change; not timed again).", ""] if reused else []),
        *([args.note, ""] if args.note else []),
        "## Median child CPU seconds per job",
        "",
        "| method | before (seed 0) | after, seed 0 | after, seed 1 (cache warm) | jobs in "
        "lasa_modern | projected job-CPU before s | after s | seed-0 metrics identical |",
        "|---|---|---|---|---|---|---|---|",
    ]
    seed0 = lambda rows: {(r["method"], r["shape"]): r for r in rows  # noqa: E731
                          if r.get("seed") in (0, None)}
    b0, a0 = seed0(before["rows"]), seed0(after["rows"])
    for m in pa:
        b, a = pb.get(m, {}), pa[m]
        same = [_same_metrics(b0[k]["values"], a0[k]["values"]) for k in a0
                if k[0] == m and k in b0]
        lines.append(f"| {m} | {_fmt(b.get('median_seed0'))} | {_fmt(a['median_seed0'])} | "
                     f"{_fmt(a['median_later'])} | {a['n_jobs']} | {_fmt(b.get('job_cpu'))} | "
                     f"{_fmt(a['job_cpu'])} | {sum(x for x, _ in same)}/{sum(n for _, n in same)}"
                     f"{' (reused)' if m in reused else ''} |")
    lines += [f"| **all** | | | | {sum(p['n_jobs'] for p in pa.values())} | {tb:.0f} | "
              f"{ta:.0f} |", "",
              "## Median child CPU by stage at seed 0 (after)", "",
              "| method | " + " | ".join(STAGES) + " |", "|---" * (len(STAGES) + 1) + "|"]
    for m, a in pa.items():
        lines.append(f"| {m} | " + " | ".join(_fmt(a["stages_seed0"][s]) for s in STAGES) + " |")
    lines += ["", "## Compilation cache (after; neural methods)", "",
              "| method | seed: shape -> training program from the cache, compile s |", "|---|---|"]
    for m, a in pa.items():
        if any(c is not None for c in a["cache"]):
            rows = [r for r in after["rows"] if r["method"] == m]
            lines.append(f"| {m} | " + "; ".join(
                f"{r['seed']}: {r['shape']} {r.get('compilation_cache')}, "
                f"{_fmt(r.get('seconds_compile'))}" for r in rows) + " |")
    lines += [
        "", "## Projected lasa_modern wall on 2 cores", "",
        f"Before: {tb:.0f} job-CPU seconds / 2 workers = **{tb / 2 / 60:.0f} min**; after: "
        f"{ta:.0f} / 2 = **{ta / 2 / 60:.0f} min** (target: 60 min). With the slice's mean "
        f"job instead of its median (a heavy shape such as CLF-DM's Sshape weighs in): before "
        f"{tb_mean:.0f} / 2 = {tb_mean / 2 / 60:.0f} min, after {ta_mean:.0f} / 2 = "
        f"{ta_mean / 2 / 60:.0f} min.",
        "",
        "Assumptions: a method's median job on the 3-shape slice stands for its 30 shapes; a "
        "seeded method's seeds 1 and 2 cost what its seed-1 job costs on the slice (before: what "
        "seed 0 costs; after: the training program of that shape then comes from the cache); "
        "two workers never idle; the parent's own CPU (Hydra, the pre-sweep check, the report) "
        "left out; two cores free of other work. A projection from a slice on a shared machine: "
        "the real figure is the sweep's own wall time, recorded when the lead runs it.",
        "",
    ]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "lasa_modern_projection.md", "\n".join(lines))
    atomic_write_text(out / "lasa_modern_projection.json", json.dumps(
        {"before": before, "after": after, "projection_before": pb, "projection_after": pa},
        indent=1, default=float))
    print("\n".join(lines))
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="cmd", required=True)
    run = sub.add_parser("run", help="time the slice with the installed lfdbench")
    run.add_argument("--label", default="after")
    run.add_argument("--json", required=True)
    run.add_argument("--shapes", default=",".join(SLICE))
    run.add_argument("--methods", default=",".join(SEEDED + UNSEEDED))
    run.add_argument("--seeds", default="0", help="seeds of the seeded methods, e.g. 0,1")
    run.add_argument("--cache", default=None, help="compilation cache folder (default: a new "
                                                    "empty one)")
    run.add_argument("--keep", default=None, help="write the job folders here")
    cmp_ = sub.add_parser("compare", help="write the projection page")
    cmp_.add_argument("before")
    cmp_.add_argument("after")
    cmp_.add_argument("--out", default=str(REPO / "results" / "benchmarks"))
    cmp_.add_argument("--note", default="")
    args = parser.parse_args(argv)
    return cmd_run(args) if args.cmd == "run" else cmd_compare(args)


if __name__ == "__main__":
    sys.exit(main())
