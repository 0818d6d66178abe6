"""DMP's rollouts on the compiled DOP853 and rhs, against the code before.

``DMP.rollout`` superposes two start-independent unit responses integrated by DOP853. Before,
scipy's ``solve_ivp`` integrated them on a numpy rhs (``DMP._numpy_rhs``, kept as the
reference). Now an own compiled implementation of scipy's DOP853 with the rhs inlined
(``methods/dmp/kernels.py``) does. In one process, this script:

1. times one rhs call, numpy and the compiled kernel through its Python closure (CPU
   microseconds, medians of ``--repeats`` blocks of 2,000 calls, interleaved), and one
   integration of the 30 T long grid: scipy on the numpy rhs, scipy on the compiled rhs,
   the compiled DOP853;
2. times the whole LASA evaluation (``task.evaluate``: 7 reproduction, 7 long rollouts and
   one grid call of 16 starts, 15 integrations) of one fitted model per shape
   (``--shapes``) three ways, interleaved, ``--eval-repeats`` times: the code before, scipy
   on the compiled rhs, the compiled DOP853 (the new code);
3. evaluates all 30 shapes (or ``--compare``) with the code before and the new code and
   reports every metric's relative change (wall-clock metrics left out) and any rollout
   whose status or goal time changed.

Usage::

    python benchmarks/bench_dmp_rollout.py [--repeats 7] [--shapes Sshape Angle Leaf_1]

Writes ``results/benchmarks/dmp_rollout.md`` and ``dmp_rollout.json``.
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

from lfdbench import atomic_write_text  # noqa: E402
from lfdbench.records import machine_summary  # noqa: E402

SKIPPED = ("TrainingTime", "IntegrationSpeed")  # wall-clock metrics


def fitted(shape: str):
    from lfdbench.methods.dmp import DMP
    from lfdbench.tasks.lasa import LASA

    task = LASA(shape=shape).load()
    return task, DMP().fit(task.fit_sets()["main"])


def _old_unit_responses(self, rel):
    """The code before: scipy on the numpy rhs, integrated on every call."""
    return self._integrate_responses(rel, self._numpy_rhs())


def _scipy_kernel_rhs(self, rel):
    return self._integrate_responses(rel, self._rhs())


VARIANTS = {"before": _old_unit_responses, "scipy+kernel rhs": _scipy_kernel_rhs,
            "compiled": None}


def _evaluate(task, model, variant: str):
    """``task.evaluate`` of ``model`` with one variant of ``_unit_responses``."""
    from lfdbench.methods.dmp import DMP

    patch = VARIANTS[variant]
    if patch is None:
        return task.evaluate({"main": model})
    with mock.patch.object(DMP, "_unit_responses", patch):
        return task.evaluate({"main": model})


def per_call(model, task, repeats: int, calls: int = 2000) -> dict:
    """Median CPU microseconds per rhs call, numpy and kernel."""
    demo = task.fit_sets()["main"][0]
    rel = np.arange(0.0, 3 * demo.duration, demo.dt)
    h, hd, p, pd = model._integrate_responses(rel, model._numpy_rhs())
    m = 1 + model.n_dims_
    states = np.hstack([h[:, None], p, model.tau_ * hd[:, None], model.tau_ * pd])
    states = [np.ascontiguousarray(states[k]) for k in range(0, len(rel), len(rel) // 50)]
    times_ = [float(rel[k]) for k in range(0, len(rel), len(rel) // 50)]
    assert states[0].shape == (2 * m,)
    pairs = {"numpy": model._numpy_rhs(), "kernel": model._rhs()}
    for f in pairs.values():
        f(times_[0], states[0])
    runs = {"numpy": [], "kernel": []}
    n = len(states)
    for _ in range(repeats):
        for label, f in pairs.items():
            c = time.process_time()
            for k in range(calls):
                f(times_[k % n], states[k % n])
            runs[label].append((time.process_time() - c) / calls * 1e6)
    med = {k: statistics.median(v) for k, v in runs.items()}
    print(f"rhs call: numpy {med['numpy']:.2f} us, kernel {med['kernel']:.2f} us "
          f"({med['kernel'] / med['numpy']:.3f}x)", flush=True)
    return {"us": med, "runs_us": runs, "ratio": med["kernel"] / med["numpy"],
            "state_size": 2 * m}


def integration(model, task, repeats: int) -> dict:
    """CPU seconds of one integration of the unit responses on the 30 T long grid."""
    demo = task.fit_sets()["main"][0]
    rel = np.arange(0.0, 30 * demo.duration, demo.dt)
    ways = {"scipy, numpy rhs": lambda: model._integrate_responses(rel, model._numpy_rhs()),
            "scipy, compiled rhs": lambda: model._integrate_responses(rel, model._rhs()),
            "compiled DOP853": lambda: model._unit_responses(rel)}
    for f in ways.values():
        f()
    runs = {k: [] for k in ways}
    for _ in range(repeats):
        for k, f in ways.items():
            c = time.process_time()
            f()
            runs[k].append(time.process_time() - c)
    med = {k: statistics.median(v) for k, v in runs.items()}
    print("one integration (" + str(len(rel)) + " outputs): "
          + ", ".join(f"{k} {v * 1e3:.1f} ms" for k, v in med.items()), flush=True)
    return {"n_out": len(rel), "s": med, "runs_s": runs}


def evaluation_cpu(shapes, repeats: int) -> list[dict]:
    rows = []
    for shape in shapes:
        task, model = fitted(shape)
        for v in VARIANTS:  # warm: the kernel loaded, the task's DTW warmed
            _evaluate(task, model, v)
        runs = {v: [] for v in VARIANTS}
        for _ in range(repeats):
            for v in VARIANTS:
                c = time.process_time()
                _evaluate(task, model, v)
                runs[v].append(time.process_time() - c)
        med = {v: statistics.median(r) for v, r in runs.items()}
        row = {"shape": shape, "cpu_s": med, "runs_s": runs,
               "ratios": {v: med[v] / med["before"] for v in VARIANTS}}
        rows.append(row)
        print(f"{shape}: evaluate CPU " + ", ".join(f"{v} {med[v]:.3f} s" for v in VARIANTS)
              + f" ({row['ratios']['compiled']:.2f}x)", flush=True)
    return rows


def _ends(res) -> list:
    d = res.details
    return ([(k, v["status"]) for k, v in d["reproduction"].items()]
            + [(k, v["status"], v["t_goal"]) for k, v in d["long"].items()]
            + [(g["status"], g["t_goal"]) for g in d["grid"]])


def _committed(shape: str) -> dict | None:
    found = sorted((REPO / "results" / "lasa_all").glob(f"dmp__lasa_{shape}-v*__*/run.json"))
    if not found:
        return None
    return json.loads(found[-1].read_text()).get("metrics", {})


def compare(shapes) -> dict:
    """Old and new metrics of every shape, their relative changes and changed ends."""
    per_shape, worst = [], {}
    for shape in shapes:
        task, model = fitted(shape)
        old = _evaluate(task, model, "before")
        new = _evaluate(task, model, "compiled")
        changes, same_committed = {}, None
        committed = _committed(shape)
        for k, va in old.metrics.items():
            if k in SKIPPED:
                continue
            vb = new.metrics[k]
            if isinstance(va, (int, float)) and isinstance(vb, (int, float)):
                rel = 0.0 if va == vb else abs(vb - va) / (abs(va) or 1.0)
            else:
                rel = 0.0 if va == vb else None  # a changed string ("7/7") or None
            changes[k] = {"before": va, "new": vb, "relative_change": rel}
            prev = worst.get(k, {"relative_change": 0.0})
            if rel is None or (prev["relative_change"] is not None
                               and rel > prev["relative_change"]):
                worst[k] = {"relative_change": rel, "shape": shape}
            worst.setdefault(k, {"relative_change": 0.0, "shape": None})
        if committed is not None:
            same_committed = sum(committed.get(k) == v["before"] for k, v in changes.items())
        ends = [[list(x), list(y)] for x, y in zip(_ends(old), _ends(new)) if x != y]
        moved = sum(v["relative_change"] != 0.0 for v in changes.values())
        per_shape.append({"shape": shape, "metrics": changes, "moved": moved,
                          "of": len(changes), "ends_changed": ends,
                          "before_equals_committed": same_committed})
        top = max((v["relative_change"] or 0.0) for v in changes.values())
        print(f"{shape}: {moved} of {len(changes)} metrics moved, largest {top:.2e}, "
              f"ends changed {len(ends)}; before == committed in {same_committed} metrics",
              flush=True)
    return {"shapes": per_shape, "worst": worst}


def to_markdown(data: dict) -> str:
    meta, m = data["meta"], data["meta"]["machine"]
    pc = data["per_call"]
    lines = [
        "# DMP rollouts: compiled DOP853 and rhs",
        "",
        f"Generated by `benchmarks/bench_dmp_rollout.py` on {meta['date']}.",
        "",
        f"Machine: {m.get('cpu')}, {m.get('logical_cores')} logical cores, {m.get('platform')}; "
        f"Python {m.get('python')}, numpy {m.get('numpy')}, scipy {m.get('scipy')}, numba "
        f"{m.get('numba')}. Load average (1 min) before / after: "
        f"{meta['load_before']:.2f} / {meta['load_after']:.2f} (`uptime` before: "
        f"{meta['uptime_before']}). CPU time (`time.process_time`), one process.",
        "",
        "`DMP.rollout` superposes two start-independent unit responses integrated by DOP853 "
        "(rtol = atol = 1e-8, unchanged). Before: scipy's `solve_ivp` on a numpy rhs "
        "(`DMP._numpy_rhs`, kept as the tests' reference), once per rollout call. Now: an own "
        "compiled implementation of scipy's DOP853 (`methods/dmp/kernels.py`: scipy's "
        "tableau, initial step, error norm, step control, dense output at the output times) "
        "with the rhs inlined. `tests/test_dmp_kernels.py` checks the rhs against numpy "
        "(1e-12) and the integration against scipy's. A cache of responses for identical "
        "output times (the grid call repeats demonstration 1's long time grid) would save "
        "one integration of 15, the compiled one's time below per evaluation: not kept.",
        "",
        f"## One rhs call (CPU microseconds, medians of {meta['repeats']} blocks of 2,000 "
        f"calls, {meta['per_call_shape']} model, state of {pc['state_size']} numbers)",
        "",
        "| numpy | compiled, through its Python closure (what scipy would call) | ratio |",
        "|---|---|---|",
        f"| {pc['us']['numpy']:.2f} | {pc['us']['kernel']:.2f} | {pc['ratio']:.3f} |",
        "",
        f"## One integration of the unit responses ({data['integration']['n_out']:,} output "
        f"times: 30 T of {meta['per_call_shape']}'s demonstration 1; CPU ms, medians of "
        f"{meta['repeats']})",
        "",
        "| " + " | ".join(data["integration"]["s"]) + " |",
        "|" + "---|" * len(data["integration"]["s"]),
        "| " + " | ".join(f"{v * 1e3:.1f}" for v in data["integration"]["s"].values()) + " |",
        "",
        f"## `task.evaluate` CPU seconds (medians of {meta['eval_repeats']}, variants "
        "interleaved)",
        "",
        "| shape | before | scipy, compiled rhs | compiled DOP853 (now) | ratio now / before |",
        "|---|---|---|---|---|",
    ]
    for e in data["evaluation"]:
        cpu = e["cpu_s"]
        lines.append(
            f"| {e['shape']} | {cpu['before']:.3f} | {cpu['scipy+kernel rhs']:.3f} | "
            f"{cpu['compiled']:.3f} | {e['ratios']['compiled']:.2f} |")
    cmp_ = data["comparison"]
    shapes = cmp_["shapes"]
    n_changed = sum(len(s["ends_changed"]) for s in shapes)
    moved = sum(s["moved"] for s in shapes)
    total = sum(s["of"] for s in shapes)
    committed = [s["before_equals_committed"] for s in shapes]
    lines += [
        "",
        f"## Metrics of all {len(shapes)} shapes, before -> now (wall-clock metrics "
        "left out)",
        "",
        f"{moved} of {total} metric values moved; rollouts whose status or goal time "
        f"changed: {n_changed}. "
        + (f"The code before reproduces the committed `results/lasa_all` DMP records in "
           f"{sum(c or 0 for c in committed)} of {total} metric values."
           if all(c is not None for c in committed) else ""),
        "",
        "| metric | largest relative change | shape |",
        "|---|---|---|",
    ]
    for k, w in cmp_["worst"].items():
        rel = w["relative_change"]
        rel_s = "changed (not numeric)" if rel is None else ("0" if rel == 0 else f"{rel:.2e}")
        lines.append(f"| {k} | {rel_s} | {w['shape'] or '-'} |")
    lines += ["", "| shape | metrics moved | largest relative change | ends changed |",
              "|---|---|---|---|"]
    for s in shapes:
        top = max((v["relative_change"] or 0.0) for v in s["metrics"].values())
        lines.append(f"| {s['shape']} | {s['moved']} of {s['of']} | "
                     f"{'0' if top == 0 else f'{top:.2e}'} | {len(s['ends_changed'])} |")
    lines.append("")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--eval-repeats", type=int, default=3)
    parser.add_argument("--shapes", nargs="*", default=["Sshape", "Angle", "Leaf_1"])
    parser.add_argument("--compare", nargs="*", default=None,
                        help="shapes of the metric comparison (default: all 30)")
    parser.add_argument("--out", type=Path, default=REPO / "results" / "benchmarks")
    parser.add_argument("--render", action="store_true",
                        help="only write the .md again from the .json of the last run")
    args = parser.parse_args(argv)
    if args.render:
        data = json.loads((args.out / "dmp_rollout.json").read_text())
        atomic_write_text(args.out / "dmp_rollout.md", to_markdown(data))
        return 0
    from lfdbench.tasks.lasa import shape_names

    load_before = os.getloadavg()[0]
    uptime = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    task, model = fitted(args.shapes[0])
    calls = per_call(model, task, args.repeats)
    one = integration(model, task, args.repeats)
    evals = evaluation_cpu(args.shapes, args.eval_repeats)
    comparison = compare(args.compare if args.compare else shape_names())
    meta = {"date": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
            "machine": machine_summary(("numpy", "scipy", "numba")),
            "load_before": load_before, "load_after": os.getloadavg()[0],
            "uptime_before": uptime, "repeats": args.repeats,
            "eval_repeats": args.eval_repeats, "per_call_shape": args.shapes[0]}
    data = {"meta": meta, "per_call": calls, "integration": one, "evaluation": evals,
            "comparison": comparison}
    args.out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out / "dmp_rollout.json", json.dumps(data, indent=2, default=float))
    atomic_write_text(args.out / "dmp_rollout.md", to_markdown(data))
    print(f"wrote {args.out / 'dmp_rollout.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
