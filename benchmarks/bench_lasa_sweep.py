"""Job-seconds of the ``lasa_all`` sweep (or a slice of it) by stage, before/after a change.

Each job runs as a sweep worker runs it (:func:`lfdbench.runner.run_job`: a forked child
with its time limit, figures on, every output written), one job at a time, in a
temporary folder, ``force`` on. Per job it records the wall time, the child's CPU
seconds (``getrusage`` of the children) and the child's CPU by stage, read from the
runner's stage callback in the child: loading, fit, rollouts (time inside the method's
``rollout``), metrics (the rest of the evaluation: DTW, Frechet, ...), and figures plus
records (from the start of the figures to the child's end).

Two steps, because "before" is another checkout::

    # each with the venv of the code to time (the script itself may come from either)
    python benchmarks/bench_lasa_sweep.py run --label before --json /tmp/before.json
    python benchmarks/bench_lasa_sweep.py run --label after --json /tmp/after.json
    python benchmarks/bench_lasa_sweep.py compare /tmp/before.json /tmp/after.json

``run`` takes ``--shapes`` (default: a 5-shape slice; ``all`` for the 30) and
``--methods`` (default: the five of ``conf/experiment/lasa_all.yaml``) and ``--keep DIR``
(keep the job folders, e.g. for ``scripts/before_after.py``). ``compare`` writes
``results/benchmarks/lasa_sweep.md`` (+ ``.json``): sums and medians per stage and per
method, and the projected ``lasa_all`` wall on 2 cores: the committed sweep's
job-seconds per method (``results/lasa_all``) times that method's after/before CPU
ratio on the slice, divided by 2 workers. On a shared machine wall times are inflated
by the other processes; CPU seconds are the comparable figure.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path
from lfdbench import atomic_write_text

REPO = Path(__file__).resolve().parents[1]
SLICE = ["Angle", "RShape", "Saeghe", "Sharpc", "Sshape"]
METHODS = ["vfp", "cvfp", "dmp", "seds", "clfdm"]
#: job-seconds of lasa_all on main as issue #15 measured them (2 workers, 8.6 min wall)
ISSUE_JOB_SECONDS = 972.0
STAGES = ["load", "fit", "rollouts", "metrics", "figures_records"]  # child CPU per stage


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


class _RolloutTimer:
    """Wraps a method class's ``rollout`` to sum its CPU seconds (in whichever process runs it)."""

    spent = [0.0]

    def __init__(self, cls):
        self.cls, self.orig = cls, cls.__dict__.get("rollout")
        inherited = cls.rollout

        def timed(model, *args, **kwargs):
            c0 = time.process_time()
            try:
                return inherited(model, *args, **kwargs)
            finally:
                _RolloutTimer.spent[0] += time.process_time() - c0

        cls.rollout = timed

    def restore(self):
        if self.orig is None:
            del self.cls.rollout
        else:
            self.cls.rollout = self.orig


def run_one(method: str, shape: str, folder: Path, seed: int | None = None) -> dict:
    import lfdbench.api as lb
    from lfdbench import registry
    from lfdbench.runner import JobSpec, run_job

    settings = {} if seed is None else {"seed": seed}
    cfg = lb.job_config(method, "lasa", task_params={"shape": shape}, force=True, figures=True,
                        **settings)
    spec = JobSpec.from_config(cfg)
    events = folder / f"{spec.id}.events"

    def on_stage(stage: str):  # runs in the job's child
        with open(events, "a") as fh:
            fh.write(json.dumps({"stage": stage, "cpu": time.process_time(),
                                 "rollout_cpu": _RolloutTimer.spent[0]}) + "\n")

    timer = _RolloutTimer(registry.get_class("method", method))
    try:
        w0, c0 = time.perf_counter(), _children_cpu()
        rec = run_job(cfg, folder / spec.id, on_stage=on_stage)
        wall, cpu = time.perf_counter() - w0, _children_cpu() - c0
    finally:
        timer.restore()
    marks = [json.loads(line) for line in events.read_text().splitlines()]
    at = {m["stage"].split(" ")[0]: m for m in marks}  # loading, fitting, evaluating, figures
    stages = dict.fromkeys(STAGES, None)
    if {"loading", "fitting", "evaluating", "figures"} <= set(at):
        rollouts = at["figures"]["rollout_cpu"] - at["evaluating"]["rollout_cpu"]
        stages.update(load=at["fitting"]["cpu"],
                      fit=at["evaluating"]["cpu"] - at["fitting"]["cpu"],
                      rollouts=rollouts,
                      metrics=at["figures"]["cpu"] - at["evaluating"]["cpu"] - rollouts,
                      figures_records=cpu - at["figures"]["cpu"])
    return {"method": method, "shape": shape, "seed": seed, "status": rec.get("status"),
            "wall": wall, "fit_info": (rec.get("method") or {}).get("fit_info"),
            "cpu": cpu, **stages, "values": rec.get("metrics")}


def cmd_run(args) -> int:
    from lfdbench import __file__ as lfd_file
    from lfdbench.records import git_commit, machine_summary

    shapes = None if args.shapes == "all" else args.shapes.split(",")
    if shapes is None:
        from lfdbench.tasks.lasa.task import shape_names
        shapes = list(shape_names())
    methods = args.methods.split(",")
    rows = []
    load_before = os.getloadavg()[0]
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="bench_lasa_sweep_") as tmp:
        folder = Path(args.keep) if args.keep else Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        for shape in shapes:
            for method in methods:
                row = run_one(method, shape, folder)
                rows.append(row)
                print(f"{args.label}: {method:6s} {shape:18s} {row['status']:7s} cpu "
                      f"{row['cpu']:6.2f} s wall {row['wall']:6.2f} s", flush=True)
    meta = {"label": args.label, "date": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
            "machine": machine_summary(("numpy", "scipy", "dtaidistance", "matplotlib")),
            "load_before": load_before, "load_after": os.getloadavg()[0],
            "wall_total": time.perf_counter() - t0, "lfdbench": str(Path(lfd_file).parent),
            "git": git_commit(), "shapes": shapes, "methods": methods}
    atomic_write_text(Path(args.json), json.dumps({"meta": meta, "rows": rows}, indent=1, default=float))
    print(f"wrote {args.json}")
    return 0


def _sum(rows, key):
    vals = [r[key] for r in rows if r.get(key) is not None]
    return sum(vals) if vals else float("nan")


def _committed_job_seconds() -> dict:
    """Per method: summed total_s of the committed lasa_all records (their own machine and load)."""
    out = {}
    for path in (REPO / "results" / "lasa_all").glob("*/run.json"):
        rec = json.loads(path.read_text())
        name = rec["method"]["name"]
        out[name] = out.get(name, 0.0) + float(rec["timings"].get("total_s") or 0.0)
    return out


def _same_metrics(a: dict | None, b: dict | None) -> tuple[int, int]:
    """(metrics equal, metrics compared), wall-clock ones left out."""
    if not a or not b:
        return 0, 0
    keys = [k for k in a if k not in ("TrainingTime", "IntegrationSpeed")]
    same = sum(1 for k in keys if a.get(k) == b.get(k))
    return same, len(keys)


def cmd_compare(args) -> int:
    before = json.loads(Path(args.before).read_text())
    after = json.loads(Path(args.after).read_text())
    key = lambda r: (r["method"], r["shape"])  # noqa: E731
    b_rows, a_rows = {key(r): r for r in before["rows"]}, {key(r): r for r in after["rows"]}
    pairs = [(b_rows[k], a_rows[k]) for k in b_rows if k in a_rows]
    methods = list(dict.fromkeys(r["method"] for r, _ in pairs))
    mb, ma = before["meta"], after["meta"]
    lines = [
        "# lasa_all sweep: job CPU seconds by stage, before / after",
        "",
        f"Generated by `benchmarks/bench_lasa_sweep.py` ({ma['date']}).",
        "",
        f"Machine: {ma['machine']['cpu']}, {ma['machine']['logical_cores']} logical cores, "
        f"{ma['machine']['platform']}; Python {ma['machine']['python']}, numpy "
        f"{ma['machine']['numpy']}, scipy {ma['machine']['scipy']}, dtaidistance "
        f"{ma['machine']['dtaidistance']}, matplotlib {ma['machine']['matplotlib']}.",
        f"SHARED machine: load average (1 min) before / after each run: "
        f"{mb['load_before']:.2f} / {mb['load_after']:.2f} (before), "
        f"{ma['load_before']:.2f} / {ma['load_after']:.2f} (after). Wall times are inflated by "
        "the other processes; CPU seconds are the figure to compare.",
        "",
        f"Slice: {len(pairs)} jobs ({', '.join(sorted({r['shape'] for r, _ in pairs}))} x "
        f"{', '.join(methods)}), one job at a time, each as a sweep worker runs it (forked "
        "child, figures on). Before: "
        f"{(mb.get('git') or {}).get('commit', '?')[:10]}; after: "
        f"{(ma.get('git') or {}).get('commit', '?')[:10]}"
        f"{' (with uncommitted changes)' if (ma.get('git') or {}).get('dirty') else ''}.",
        "",
        *([args.note, ""] if args.note else []),
        "## Summed child CPU seconds by stage",
        "",
        "| stage | before s | after s | after / before |",
        "|---|---|---|---|",
    ]
    b_list, a_list = [p[0] for p in pairs], [p[1] for p in pairs]
    for stage in STAGES + ["cpu", "wall"]:
        sb, sa = _sum(b_list, stage), _sum(a_list, stage)
        name = {"cpu": "**all (child CPU)**", "wall": "wall (one job at a time)"}.get(stage, stage)
        lines.append(f"| {name} | {sb:.1f} | {sa:.1f} | {sa / sb:.2f} |")
    lines += ["", "## Per method (child CPU seconds)", "",
              "| method | before sum | after sum | ratio | median per job before | after | "
              "metrics identical |", "|---|---|---|---|---|---|---|"]
    ratios = {}
    for m in methods:
        pb = [b for b, _ in pairs if b["method"] == m]
        pa = [a for _, a in pairs if a["method"] == m]
        same = [_same_metrics(b["values"], a["values"]) for b, a in pairs if b["method"] == m]
        ratios[m] = _sum(pa, "cpu") / _sum(pb, "cpu")
        lines.append(f"| {m} | {_sum(pb, 'cpu'):.1f} | {_sum(pa, 'cpu'):.1f} | {ratios[m]:.2f} | "
                     f"{statistics.median(r['cpu'] for r in pb):.2f} | "
                     f"{statistics.median(r['cpu'] for r in pa):.2f} | "
                     f"{sum(s for s, _ in same)}/{sum(n for _, n in same)} |")
    overall = _sum(a_list, "cpu") / _sum(b_list, "cpu")
    committed = _committed_job_seconds()
    projected = sum(committed.get(m, 0.0) * ratios.get(m, 1.0) for m in committed)
    total = sum(committed.values())
    lines += [
        "", "## Projected lasa_all wall on 2 cores", "",
        f"Issue #15 measured {ISSUE_JOB_SECONDS:.0f} job-seconds for the 150 jobs on main; scaled by "
        f"the slice's overall CPU ratio {overall:.2f}: {ISSUE_JOB_SECONDS * overall:.0f} "
        f"job-seconds, so about **{ISSUE_JOB_SECONDS * overall / 2 / 60:.1f} min** wall with 2 "
        f"workers (target 4 min). The committed `results/lasa_all` records sum to {total:.0f} "
        "job-seconds (wall per job while other work shared the cores, so inflated); scaled per "
        f"method by the ratios above: {projected:.0f}, i.e. {projected / 2 / 60:.1f} min. A "
        "projection from a 5-shape slice (heavier than the average shape) on a shared machine: "
        "the lead reruns the full sweep on a quiet "
        "one for the real figure.",
        "",
        "Metrics identical: equal values (wall-clock metrics left out) between the before and "
        "after runs of each job.",
        "",
    ]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "lasa_sweep.md", "\n".join(lines))
    atomic_write_text(out / "lasa_sweep.json", json.dumps({"before": before, "after": after,
                                                     "ratios": ratios,
                                                     "projected_job_seconds": projected},
                                                    indent=1, default=float))
    print("\n".join(lines))
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="cmd", required=True)
    run = sub.add_parser("run", help="time the slice with the installed lfdbench")
    run.add_argument("--label", default="after")
    run.add_argument("--json", required=True)
    run.add_argument("--shapes", default=",".join(SLICE), help="comma-separated, or 'all'")
    run.add_argument("--methods", default=",".join(METHODS))
    run.add_argument("--keep", default=None,
                     help="write the job folders here (for scripts/before_after.py) instead of "
                          "a temporary folder")
    cmp_ = sub.add_parser("compare", help="write the before/after page")
    cmp_.add_argument("before")
    cmp_.add_argument("after")
    cmp_.add_argument("--out", default=str(REPO / "results" / "benchmarks"))
    cmp_.add_argument("--note", default="", help="a sentence for the head of the page")
    args = parser.parse_args(argv)
    return cmd_run(args) if args.cmd == "run" else cmd_compare(args)


if __name__ == "__main__":
    sys.exit(main())
