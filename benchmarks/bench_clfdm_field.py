"""CLF-DM's field on the compiled kernels (``methods/gmr/kernels.py``) against numpy.

``CLFDM.predict`` and ``CLFDM.jacobian`` run numba kernels; ``_numpy_predict`` and
``_numpy_jacobian`` are the numpy formulas they replaced. In one process, this script:

1. times one call of each on 1 and 5 states (CPU microseconds, medians of ``--repeats``
   blocks of calls, old and new interleaved), as a rollout calls them (its fittedness
   check done once, ``Method._fitted_checked``);
2. runs the whole LASA evaluation (``task.evaluate``: 7 reproduction, 7 long, 16 grid
   rollouts) of one fitted model per shape (``--shapes``) with the numpy field patched back
   in and with the kernels, and reports its CPU seconds, the ratio, the statuses, and every
   metric's relative change (the kernels sum in another order than numpy; BDF in CLF-DM's
   thin sliding layer amplifies the ~1e-13 differences: a number-moving change);
3. in fresh processes, times the kernels' import (numba's import and their load) with the
   warm disk cache and with an empty one (``LFDBENCH_CACHE`` set to a new folder: numba
   compiles them).

Usage::

    python benchmarks/bench_clfdm_field.py [--repeats 7] [--shapes Sshape Saeghe]

Writes ``results/benchmarks/clfdm_field.md`` and ``clfdm_field.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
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

#: run in a fresh process: CPU and wall seconds of importing the kernels module
_IMPORT_CODE = """
import json, time
import lfdbench.methods.gmr  # the plugin (discovery imports it): not timed
from lfdbench import import_numba
c0 = time.process_time()
import_numba()
c1 = time.process_time()
from lfdbench.methods.gmr import kernels
c2 = time.process_time()
print(json.dumps({"cpu_s": c2 - c0, "numba_import_cpu_s": c1 - c0, "kernels_cpu_s": c2 - c1,
                  "cache": kernels.CACHE_FOLDER}))
"""


def fitted(shape: str):
    from lfdbench.methods.gmr import CLFDM
    from lfdbench.tasks.lasa import LASA

    task = LASA(shape=shape).load()
    return task, CLFDM().fit(task.fit_sets()["main"])


def per_call(model, demos, repeats: int, calls: int = 2000) -> list[dict]:
    """Median CPU microseconds per call of the kernel and numpy field, 1 and 5 states."""
    states = np.vstack([d.x[::37] for d in demos])
    rows = []
    model._fitted_checked = True  # as inside Method.rollout
    try:
        for n_points in (1, 5):
            X = np.ascontiguousarray(states[:n_points])
            pairs = {"predict": (model._numpy_predict, model.predict),
                     "jacobian": (model._numpy_jacobian, model.jacobian)}
            for name, (old, new) in pairs.items():
                old(X), new(X)
                times = {"numpy": [], "kernel": []}
                for _ in range(repeats):
                    for label, f in (("numpy", old), ("kernel", new)):
                        c = time.process_time()
                        for _ in range(calls):
                            f(X)
                        times[label].append((time.process_time() - c) / calls * 1e6)
                med = {k: statistics.median(v) for k, v in times.items()}
                rows.append({"call": name, "n_points": n_points, "us": med, "runs_us": times,
                             "ratio": med["kernel"] / med["numpy"]})
                print(f"{name} {n_points} point(s): numpy {med['numpy']:.1f} us, kernel "
                      f"{med['kernel']:.1f} us ({rows[-1]['ratio']:.2f}x)", flush=True)
    finally:
        del model._fitted_checked
    return rows


def _ends(res) -> list:
    d = res.details
    return ([(k, v["status"]) for k, v in d["reproduction"].items()]
            + [(k, v["status"], v["t_goal"]) for k, v in d["long"].items()]
            + [(g["status"], g["t_goal"]) for g in d["grid"]])


def _bdf_rollouts(res) -> int:
    d = res.details
    return (sum("by BDF" in (v.get("message") or "") for part in ("reproduction", "long")
                for v in d[part].values())
            + sum("by BDF" in (g.get("message") or "") for g in d["grid"]))


def _committed(shape: str) -> dict | None:
    """The metrics of the committed ``results/lasa_all`` CLF-DM record of ``shape``, if any."""
    found = sorted((REPO / "results" / "lasa_all").glob(f"clfdm__lasa_{shape}-v*__*/run.json"))
    if not found:
        return None
    rec = json.loads(found[-1].read_text())
    return {"record": str(found[-1].parent.relative_to(REPO)), "metrics": rec.get("metrics", {})}


def compare_evaluation(shape: str) -> dict:
    """CPU seconds and metrics of ``task.evaluate`` with the numpy field, then the kernels."""
    from lfdbench.methods.gmr import CLFDM

    task, model = fitted(shape)
    cpu, res = {}, {}
    with mock.patch.object(CLFDM, "predict", CLFDM._numpy_predict), \
            mock.patch.object(CLFDM, "jacobian", CLFDM._numpy_jacobian):
        c = time.process_time()
        res["numpy"] = task.evaluate({"main": model})
        cpu["numpy"] = time.process_time() - c
    c = time.process_time()
    res["kernel"] = task.evaluate({"main": model})
    cpu["kernel"] = time.process_time() - c
    a, b = res["numpy"].metrics, res["kernel"].metrics
    metrics = {}
    for k in a:
        if k in SKIPPED:
            continue
        va, vb = a[k], b[k]
        rel = None
        if isinstance(va, (int, float)) and isinstance(vb, (int, float)):
            rel = 0.0 if va == vb else (vb - va) / (abs(va) or 1.0)  # signed
        metrics[k] = {"numpy": va, "kernel": vb, "relative_change": rel}
    ends = [(x, y) for x, y in zip(_ends(res["numpy"]), _ends(res["kernel"])) if x != y]
    committed = _committed(shape)
    if committed is not None:  # the numpy reference is main's field: same numbers as committed
        same = [k for k in metrics if committed["metrics"].get(k) == a[k]]
        committed = {"record": committed["record"], "identical": len(same),
                     "of": len(metrics)}
    out = {"shape": shape, "cpu_s": cpu, "cpu_ratio": cpu["kernel"] / cpu["numpy"],
           "same_ends": not ends, "ends_changed": [[list(x), list(y)] for x, y in ends],
           "numpy_vs_committed": committed,
           "bdf_rollouts": {k: _bdf_rollouts(r) for k, r in res.items()},
           "diverged": {k: r.metrics["DivergedRollouts"] for k, r in res.items()},
           "metrics": metrics}
    print(f"{shape}: evaluate CPU numpy {cpu['numpy']:.1f} s, kernel {cpu['kernel']:.1f} s "
          f"({out['cpu_ratio']:.2f}x), same ends {out['same_ends']}", flush=True)
    for k, m in metrics.items():
        print(f"  {k}: {m['numpy']!r} -> {m['kernel']!r}"
              + (f"  rel {m['relative_change']:+.2e}" if m["relative_change"] is not None else ""))
    for x, y in ends:
        print(f"  rollout end changed: {x} -> {y}")
    if committed is not None:
        print(f"  numpy reference vs {committed['record']}: {committed['identical']} of "
              f"{committed['of']} metrics identical")
    return out


def load_times(warm_repeats: int, cold_repeats: int) -> dict:
    """The kernels' import in fresh processes, with the warm cache and with an empty one."""
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    run = [sys.executable, "-c", _IMPORT_CODE]
    subprocess.run(run, check=True, capture_output=True, cwd=REPO, env=env)  # warms the cache
    out = {"warm": [], "empty": []}
    for _ in range(warm_repeats):
        p = subprocess.run(run, check=True, capture_output=True, text=True, cwd=REPO, env=env)
        out["warm"].append(json.loads(p.stdout))
    for _ in range(cold_repeats):
        with tempfile.TemporaryDirectory() as folder:
            p = subprocess.run(run, check=True, capture_output=True, text=True, cwd=REPO,
                               env={**env, "LFDBENCH_CACHE": folder})
            out["empty"].append(json.loads(p.stdout))
    for kind, runs in out.items():
        cpu = statistics.median(r["cpu_s"] for r in runs)
        load = statistics.median(r["kernels_cpu_s"] for r in runs)
        print(f"kernel import, {kind} cache: CPU median {cpu:.2f} s (the kernels' load or "
              f"compilation after numba's import: {load:.2f} s)", flush=True)
    return out


def to_markdown(data: dict) -> str:
    meta, m = data["meta"], data["meta"]["machine"]
    lines = [
        "# CLF-DM's field on compiled kernels",
        "",
        f"Generated by `benchmarks/bench_clfdm_field.py` on {meta['date']}.",
        "",
        f"Machine: {m.get('cpu')}, {m.get('logical_cores')} logical cores, {m.get('platform')}; "
        f"Python {m.get('python')}, numpy {m.get('numpy')}, numba "
        f"{m.get('numba')}. Load average (1 min) before / after: "
        f"{meta['load_before']:.2f} / {meta['load_after']:.2f} (`uptime` before: "
        f"{meta['uptime_before']}). CPU time (`time.process_time`).",
        "",
        "`CLFDM.predict` and `CLFDM.jacobian` run numba kernels (`methods/gmr/kernels.py`, one "
        "loop per state); `CLFDM._numpy_predict` / `_numpy_jacobian` are the numpy formulas "
        "they replaced (StackedGMR, the WSAQF gradient and Hessian, the minimal correction). "
        "They agree to rounding (~1e-13 relative; `tests/test_clfdm_kernels.py`).",
        "",
    ]
    lines += per_call_table(data)
    lines += [
        "",
        "## `task.evaluate` (7 reproduction, 7 long, 16 grid rollouts), one fitted model, "
        "numpy field patched back in, then the kernels",
        "",
        "| shape | CPU s numpy | CPU s kernel | ratio | rollouts whose status or goal time "
        "changed | BDF rollouts numpy / kernel | DivergedRollouts |",
        "|---|---|---|---|---|---|---|",
    ]
    for e in data["evaluation"]:
        lines.append(f"| {e['shape']} | {e['cpu_s']['numpy']:.1f} | {e['cpu_s']['kernel']:.1f} | "
                     f"{e['cpu_ratio']:.2f} | {len(e['ends_changed'])} of 30 | "
                     f"{e['bdf_rollouts']['numpy']} / {e['bdf_rollouts']['kernel']} | "
                     f"{e['diverged']['numpy']} -> {e['diverged']['kernel']} |")
    lines += ["", "## Metrics, numpy field -> kernels (signed relative change; wall-clock "
              "metrics left out)", ""]
    for e in data["evaluation"]:
        lines += [f"### {e['shape']}", ""]
        c = e.get("numpy_vs_committed")
        if c:
            lines += [f"The numpy reference equals the committed record `{c['record']}` in "
                      f"{c['identical']} of {c['of']} metrics.", ""]
        for x, y in e["ends_changed"]:
            lines += [f"- end changed: `{x}` -> `{y}`"]
        if e["ends_changed"]:
            lines.append("")
        lines += ["| metric | numpy | kernel | relative change |", "|---|---|---|---|"]
        for k, v in e["metrics"].items():
            rel = v["relative_change"]
            rel_s = "-" if rel is None else ("0" if rel == 0 else f"{rel:+.2e}")
            lines.append(f"| {k} | {v['numpy']} | {v['kernel']} | {rel_s} |")
        lines.append("")
    lt = data["load"]
    lines += [
        "## Loading the kernels in a fresh process",
        "",
        "CPU seconds of `from lfdbench.methods.gmr import kernels` (numba's import and the two "
        "kernels' load from the disk cache, or their compilation), after the plugin's own "
        "import; what a sweep worker pays once (CLF-DM's `preload`) before it forks its jobs, "
        "and what plugin discovery (`lfdbench list`) never pays.",
        "",
    ]
    return "\n".join(lines + load_table(lt))


def per_call_table(data: dict) -> list[str]:
    """The markdown lines of :func:`per_call`'s rows in ``data["per_call"]``, with a heading."""
    meta = data["meta"]
    lines = [
        f"## One call (CPU microseconds, medians of {meta['repeats']} blocks of 2,000 calls, "
        f"{meta['per_call_shape']} model, states from its demonstrations, as a rollout calls)",
        "",
        "| call | states | numpy | kernel | ratio |",
        "|---|---|---|---|---|",
    ]
    for r in data["per_call"]:
        lines.append(f"| {r['call']} | {r['n_points']} | {r['us']['numpy']:.1f} | "
                     f"{r['us']['kernel']:.1f} | {r['ratio']:.3f} |")
    return lines


def load_table(lt: dict) -> list[str]:
    """The markdown lines of :func:`load_times`' result ``lt``: a row per cache state."""
    lines = [
        "| cache | runs | CPU median s (numba's import + the kernels) | of which the kernels' "
        "load (or compilation) | CPU runs s |",
        "|---|---|---|---|---|",
    ]
    for kind in ("warm", "empty"):
        runs = lt[kind]
        cpu = [r["cpu_s"] for r in runs]
        load = statistics.median(r["kernels_cpu_s"] for r in runs)
        lines.append(f"| {kind} | {len(runs)} | {statistics.median(cpu):.2f} | {load:.2f} | "
                     f"{', '.join(f'{c:.2f}' for c in cpu)} |")
    return lines + ["", "Empty cache: `LFDBENCH_CACHE` set to a new folder (numba compiles and "
                    "writes the kernels there).", ""]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--shapes", nargs="*", default=["Sshape", "Saeghe"])
    parser.add_argument("--warm-loads", type=int, default=5)
    parser.add_argument("--empty-loads", type=int, default=2)
    parser.add_argument("--out", type=Path, default=REPO / "results" / "benchmarks")
    parser.add_argument("--render", action="store_true",
                        help="only write the .md again from the .json of the last run")
    args = parser.parse_args(argv)
    if args.render:
        data = json.loads((args.out / "clfdm_field.json").read_text())
        atomic_write_text(args.out / "clfdm_field.md", to_markdown(data))
        return 0

    load_before = os.getloadavg()[0]
    uptime = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    task, model = fitted(args.shapes[0])
    calls = per_call(model, task.fit_sets()["main"], args.repeats)
    evals = [compare_evaluation(shape) for shape in args.shapes]
    loads = load_times(args.warm_loads, args.empty_loads)
    meta = {"date": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
            "machine": machine_summary(("numpy", "scipy", "numba")),
            "load_before": load_before, "load_after": os.getloadavg()[0],
            "uptime_before": uptime, "repeats": args.repeats, "per_call_shape": args.shapes[0]}
    data = {"meta": meta, "per_call": calls, "evaluation": evals, "load": loads}
    args.out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out / "clfdm_field.json", json.dumps(data, indent=2, default=float))
    atomic_write_text(args.out / "clfdm_field.md", to_markdown(data))
    print(f"wrote {args.out / 'clfdm_field.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
