"""SEDS's field on the compiled GMR kernels (``methods/gmr/kernels.py``) against numpy.

``SEDS.predict`` and ``SEDS.jacobian`` run numba kernels (``gmr_predict``, ``gmr_jacobian``:
the GMR pieces CLF-DM's kernels use too); ``_numpy_predict`` and ``_numpy_jacobian`` are
StackedGMR's numpy formulas. Before the kernels SEDS had no ``jacobian`` (the integrator's
BDF fallback took finite differences), so the "numpy" side below is the field as it was:
``predict`` patched back to ``_numpy_predict`` and ``jacobian`` to None. In one process this
script:

1. times one call of each on 1 and 5 states (CPU microseconds, medians of ``--repeats``
   blocks of calls, old and new interleaved; ``bench_clfdm_field.per_call``);
2. times the LASA evaluation (``task.evaluate``: 7 reproduction, 7 long, 16 grid rollouts)
   of one fitted model on a few shapes (``--timed``), numpy and kernels interleaved
   ``--eval-repeats`` times (CPU medians);
3. for every LASA shape (``--shapes``, default all 30) fits SEDS once and evaluates it with
   the numpy field and with the kernels: every metric's relative change (wall-clock
   metrics left out), the rollouts whose status or goal time changed, the numpy side
   against the committed ``results/lasa_all`` record, and the CPU seconds of both;
4. times the kernels module's import in fresh processes (``bench_clfdm_field.load_times``).

Usage::

    python benchmarks/bench_seds_field.py [--repeats 7] [--timed Leaf_1 Sshape Snake]

Writes ``results/benchmarks/seds_field.md`` and ``seds_field.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from datetime import datetime, timezone
from pathlib import Path
from unittest import mock

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bench_clfdm_field import (SKIPPED, _bdf_rollouts, _ends, load_table, load_times,  # noqa: E402
                               per_call, per_call_table)

from lfdbench import atomic_write_text  # noqa: E402
from lfdbench.records import machine_summary  # noqa: E402


def fitted(shape: str):
    from lfdbench.methods.gmr import SEDS
    from lfdbench.tasks.lasa import LASA

    task = LASA(shape=shape).load()
    return task, SEDS().fit(task.fit_sets()["main"])


def _numpy_field():
    """The field before the kernels: numpy predict, no analytic Jacobian."""
    from lfdbench.methods.gmr import SEDS

    stack = mock.patch.object(SEDS, "predict", SEDS._numpy_predict)
    jac = mock.patch.object(SEDS, "jacobian", None)
    return stack, jac


def _evaluate(task, model, field: str):
    """``(cpu_s, result)`` of ``task.evaluate`` with the ``"numpy"`` or ``"kernel"`` field."""
    if field == "numpy":
        stack, jac = _numpy_field()
        with stack, jac:
            c = time.process_time()
            res = task.evaluate({"main": model})
            return time.process_time() - c, res
    c = time.process_time()
    res = task.evaluate({"main": model})
    return time.process_time() - c, res


def timed_evaluation(shape: str, repeats: int) -> dict:
    """CPU medians of ``task.evaluate``, numpy and kernels interleaved (order alternating)."""
    task, model = fitted(shape)
    cpu = {"numpy": [], "kernel": []}
    for r in range(repeats):
        for field in (("numpy", "kernel") if r % 2 == 0 else ("kernel", "numpy")):
            cpu[field].append(_evaluate(task, model, field)[0])
    med = {k: statistics.median(v) for k, v in cpu.items()}
    print(f"{shape}: evaluate CPU median numpy {med['numpy']:.2f} s, kernel "
          f"{med['kernel']:.2f} s ({med['kernel'] / med['numpy']:.2f}x)", flush=True)
    return {"shape": shape, "cpu_s": med, "runs_s": cpu, "ratio": med["kernel"] / med["numpy"]}


def _committed(shape: str) -> dict | None:
    found = sorted((REPO / "results" / "lasa_all").glob(f"seds__lasa_{shape}-v*__*/run.json"))
    if not found:
        return None
    rec = json.loads(found[-1].read_text())
    return {"record": str(found[-1].parent.relative_to(REPO)), "metrics": rec.get("metrics", {})}


def _statuses(ends: list) -> list:
    """The rollout ends without their goal times: what a status change changes."""
    return [tuple(v for v in e if not isinstance(v, float)) for e in ends]


def grid_divergence(task, model) -> dict:
    """Where the grid rollouts of the numpy field and of the kernels part: the first sample
    time at which any of them differ by more than 1e-9 (data units), and the largest
    difference over the samples both have (the task's grid, rollouts as in its evaluate)."""
    from lfdbench.tasks.lasa.task import _long_grid, grid_starts

    first = task.demos_[0]
    starts = grid_starts(first.x, task.grid_per_axis)
    t = _long_grid(first.duration, first.dt, task.horizon_factor)
    stack, jac = _numpy_field()
    with stack, jac:
        old = model.rollout(starts, t, goal_radius=task.goal_radius)
    new = model.rollout(starts, t, goal_radius=task.goal_radius)
    t_part, worst = None, 0.0
    for a, b in zip(old, new):
        n = min(len(a.t), len(b.t))
        d = np.abs(a.x[:n] - b.x[:n]).max(axis=1)
        if n and d.max() > 1e-9:
            j = int(np.argmax(d > 1e-9))
            t_part = a.t[j] if t_part is None else min(t_part, a.t[j])
        worst = max(worst, float(d.max()) if n else 0.0)
    return {"first_difference_t": None if t_part is None else float(t_part),
            "max_difference": worst}


def compare_shape(shape: str) -> dict:
    """Metrics, rollout ends and CPU of one fitted model, numpy field then kernels."""
    task, model = fitted(shape)
    cpu, res = {}, {}
    for field in ("numpy", "kernel"):
        cpu[field], res[field] = _evaluate(task, model, field)
    a, b = res["numpy"].metrics, res["kernel"].metrics
    metrics = {}
    for k in a:
        if k in SKIPPED:
            continue
        va, vb = a[k], b.get(k)
        rel = None
        if isinstance(va, (int, float)) and isinstance(vb, (int, float)):
            rel = 0.0 if va == vb else (vb - va) / (abs(va) or 1.0)  # signed
        metrics[k] = {"numpy": va, "kernel": vb, "relative_change": rel,
                      "same": va == vb}
    ends = [(x, y) for x, y in zip(_ends(res["numpy"]), _ends(res["kernel"])) if x != y]
    statuses = _statuses(_ends(res["numpy"])) != _statuses(_ends(res["kernel"]))
    committed = _committed(shape)
    if committed is not None:
        same = [k for k in metrics if committed["metrics"].get(k) == a[k]]
        committed = {"record": committed["record"], "identical": len(same), "of": len(metrics)}
    rels = [abs(m["relative_change"]) for m in metrics.values()
            if m["relative_change"] is not None]
    out = {"shape": shape, "cpu_s": cpu, "max_abs_relative_change": max(rels, default=0.0),
           "changed": sorted(k for k, m in metrics.items() if not m["same"]),
           "ends_changed": [[list(x), list(y)] for x, y in ends],
           "status_changed": statuses,
           "grid_divergence": grid_divergence(task, model) if ends else None,
           "bdf_rollouts": {k: _bdf_rollouts(r) for k, r in res.items()},
           "diverged": {k: r.metrics["DivergedRollouts"] for k, r in res.items()},
           "numpy_vs_committed": committed, "metrics": metrics}
    print(f"{shape}: CPU {cpu['numpy']:.2f} -> {cpu['kernel']:.2f} s, max |rel| "
          f"{out['max_abs_relative_change']:.2e} ({len(out['changed'])} of {len(metrics)} "
          f"moved), ends changed {len(ends)}, BDF {out['bdf_rollouts']}, numpy vs committed "
          f"{committed and committed['identical']}/{committed and committed['of']}", flush=True)
    return out


def _fmt(rel) -> str:
    return "-" if rel is None else ("0" if rel == 0 else f"{rel:+.2e}")


def to_markdown(data: dict) -> str:
    meta, m = data["meta"], data["meta"]["machine"]
    shapes = data["shapes"]
    tot = {k: sum(s["cpu_s"][k] for s in shapes) for k in ("numpy", "kernel")}
    lines = [
        "# SEDS's field on compiled kernels",
        "",
        f"Generated by `benchmarks/bench_seds_field.py` on {meta['date']}.",
        "",
        f"Machine: {m.get('cpu')}, {m.get('logical_cores')} logical cores, {m.get('platform')}; "
        f"Python {m.get('python')}, numpy {m.get('numpy')}, numba {m.get('numba')}. Load "
        f"average (1 min) before / after: {meta['load_before']:.2f} / {meta['load_after']:.2f} "
        f"(`uptime` before: {meta['uptime_before']}). CPU time (`time.process_time`).",
        "",
        "`SEDS.predict` and `SEDS.jacobian` run numba kernels (`methods/gmr/kernels.py`: "
        "`gmr_predict`, `gmr_jacobian`, one loop per state over the GMR pieces CLF-DM's kernels "
        "call too); the numpy side is the field as it was before them: "
        "`StackedGMR.__call__` (`SEDS._numpy_predict`) and no `jacobian` (the integrator's BDF "
        "fallback then takes finite differences). Kernels and numpy agree to rounding "
        "(`tests/test_seds_kernels.py`).",
        "",
    ]
    lines += per_call_table(data)
    lines += [
        "",
        f"## `task.evaluate` CPU (7 reproduction, 7 long, 16 grid rollouts), one fitted model, "
        f"numpy and kernels interleaved, medians of {meta['eval_repeats']}",
        "",
        "| shape | CPU s numpy | CPU s kernel | ratio | runs numpy | runs kernel |",
        "|---|---|---|---|---|---|",
    ]
    for e in data["timed"]:
        lines.append(f"| {e['shape']} | {e['cpu_s']['numpy']:.2f} | {e['cpu_s']['kernel']:.2f} | "
                     f"{e['ratio']:.2f} | {', '.join(f'{c:.2f}' for c in e['runs_s']['numpy'])} "
                     f"| {', '.join(f'{c:.2f}' for c in e['runs_s']['kernel'])} |")
    n_metrics = sum(len(s["metrics"]) for s in shapes)
    n_moved = sum(len(s["changed"]) for s in shapes)
    n_ends = sum(len(s["ends_changed"]) for s in shapes)
    n_status = sum(s["status_changed"] for s in shapes)
    worst = max(shapes, key=lambda s: s["max_abs_relative_change"])
    identical = [s["numpy_vs_committed"] for s in shapes if s["numpy_vs_committed"]]
    lines += [
        "",
        f"## Every shape ({len(shapes)}): numpy field -> kernels",
        "",
        f"One fit per shape, evaluated with the numpy field and then with the kernels (one run "
        f"each; CPU {tot['numpy']:.1f} s -> {tot['kernel']:.1f} s in all, "
        f"{tot['kernel'] / tot['numpy']:.2f}x). {n_moved} of {n_metrics} metric values moved "
        f"(wall-clock metrics left out); the largest relative change is "
        f"{worst['max_abs_relative_change']:.2e} ({worst['shape']}); {n_ends} of "
        f"{30 * len(shapes)} rollouts changed their status or goal time; a status changed in "
        f"{n_status} shapes. The numpy side equals "
        f"the committed `results/lasa_all` records in "
        f"{sum(c['identical'] for c in identical)} of {sum(c['of'] for c in identical)} "
        f"metrics ({len(identical)} records).",
        "",
        "| shape | CPU s numpy | CPU s kernel | metrics moved | max relative change | "
        "largest mover | rollout ends changed | BDF rollouts numpy / kernel | DivergedRollouts |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for s in shapes:
        movers = [(abs(v["relative_change"]), k) for k, v in s["metrics"].items()
                  if v["relative_change"]]
        top = max(movers)[1] if movers else "-"
        lines.append(f"| {s['shape']} | {s['cpu_s']['numpy']:.2f} | {s['cpu_s']['kernel']:.2f} | "
                     f"{len(s['changed'])} of {len(s['metrics'])} | "
                     f"{_fmt(s['max_abs_relative_change'])} | {top} | "
                     f"{len(s['ends_changed'])} | {s['bdf_rollouts']['numpy']} / "
                     f"{s['bdf_rollouts']['kernel']} | {s['diverged']['numpy']} -> "
                     f"{s['diverged']['kernel']} |")
    keys = list(shapes[0]["metrics"])
    lines += ["", "## Largest relative change of each metric over the shapes", "",
              "| metric | max relative change | shape |", "|---|---|---|"]
    for k in keys:
        vals = [(abs(s["metrics"][k]["relative_change"] or 0.0), s["shape"],
                 s["metrics"][k]["relative_change"]) for s in shapes if k in s["metrics"]]
        best = max(vals)
        kind = None if all(s["metrics"][k]["relative_change"] is None for s in shapes) else 1
        changed = sum(not s["metrics"][k]["same"] for s in shapes)
        lines.append(f"| {k} | {_fmt(best[2]) if kind else f'{changed} shapes changed'} | "
                     f"{best[1] if best[0] else '-'} |")
    ends = [(s["shape"], x, y) for s in shapes for x, y in s["ends_changed"]]
    if ends:
        lines += ["", "Rollout ends changed (`[demonstration,] status, goal time`):", ""]
        lines += [f"- {sh}: `{x}` -> `{y}`" for sh, x, y in ends]
        lines += ["", "Where those shapes' grid rollouts part (the 16 rollouts run again with "
                  "each field): the first sample time at which any two differ by more than "
                  "1e-9 mm, and the largest difference over the samples both have. The "
                  "integrator steps the 16 starts together with one step size, so a step "
                  "decision that a last-digit difference flips changes every rollout's steps "
                  "from there on (tolerance-level differences), which the field can amplify.",
                  "", "| shape | first difference > 1e-9 mm at t (s) | largest difference (mm) |",
                  "|---|---|---|"]
        for s in shapes:
            g = s.get("grid_divergence")
            if g:
                t0 = g["first_difference_t"]
                lines.append(f"| {s['shape']} | {'-' if t0 is None else f'{t0:.3f}'} | "
                             f"{g['max_difference']:.3g} |")
    lt = data["load"]
    lines += [
        "",
        "## Loading the kernels in a fresh process",
        "",
        "CPU seconds of `from lfdbench.methods.gmr import kernels` (numba's import and the "
        "four kernels' load from the disk cache, or their compilation), after the plugin's own "
        "import: what a sweep worker pays once (SEDS's and CLF-DM's `preload`) before it forks "
        "its jobs, and what plugin discovery never pays.",
        "",
    ]
    return "\n".join(lines + load_table(lt))


def main(argv=None) -> int:
    from lfdbench.tasks.lasa.task import shape_names

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--timed", nargs="*", default=["Leaf_1", "Sshape", "Snake"])
    parser.add_argument("--eval-repeats", type=int, default=3)
    parser.add_argument("--shapes", nargs="*", default=None, help="default: every LASA shape")
    parser.add_argument("--warm-loads", type=int, default=5)
    parser.add_argument("--empty-loads", type=int, default=2)
    parser.add_argument("--out", type=Path, default=REPO / "results" / "benchmarks")
    parser.add_argument("--render", action="store_true",
                        help="only write the .md again from the .json of the last run")
    args = parser.parse_args(argv)
    if args.render:
        data = json.loads((args.out / "seds_field.json").read_text())
        atomic_write_text(args.out / "seds_field.md", to_markdown(data))
        return 0

    shapes = args.shapes or list(shape_names())
    load_before = os.getloadavg()[0]
    uptime = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    task, model = fitted(args.timed[0])
    calls = per_call(model, task.fit_sets()["main"], args.repeats)
    timed = [timed_evaluation(shape, args.eval_repeats) for shape in args.timed]
    compared = [compare_shape(shape) for shape in shapes]
    loads = load_times(args.warm_loads, args.empty_loads)
    meta = {"date": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
            "machine": machine_summary(("numpy", "scipy", "numba")),
            "load_before": load_before, "load_after": os.getloadavg()[0],
            "uptime_before": uptime, "repeats": args.repeats, "eval_repeats": args.eval_repeats,
            "per_call_shape": args.timed[0]}
    data = {"meta": meta, "per_call": calls, "timed": timed, "shapes": compared, "load": loads}
    args.out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out / "seds_field.json", json.dumps(data, indent=2, default=float))
    atomic_write_text(args.out / "seds_field.md", to_markdown(data))
    print(f"wrote {args.out / 'seds_field.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
