"""LPV-DS fit time on LASA shapes, against SEDS fitted in the same process, and their metrics.

The method is built from its generated config ``method/lpvds`` (constructor defaults). Per
shape it is fitted once untimed (imports, solver set-up), then ``--repeats`` times on fresh
clones, and so is the reference, SEDS (``method/seds``), interleaved with it so that the
machine's load hits both alike; the report gives medians, the ratio of the medians, the
phases of the LPV-DS fit (mixture, P, program) and the LMI check of the last fit. With
``--evaluate`` (default) the last LPV-DS model of each shape is evaluated under the LASA
protocol, beside the committed ``results/lasa_all`` runs of SEDS, CLF-DM and CVF-P on that
shape (read from its ``runs.csv``; those numbers were not measured here). With
``--sensitivity`` (default) Angle and JShape are also fitted with one change each (seed,
K cap, velocity-direction features, P = I).

Usage::

    python benchmarks/bench_lpvds.py [--repeats 7] [--shapes Angle GShape JShape Sine]

Writes ``results/benchmarks/lpvds_fit.md`` and ``lpvds_fit.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_baselines import machine, method_config  # noqa: E402  (shared with the baselines)

SHAPES = ["Angle", "GShape", "JShape", "Sine"]
SHOWN = ["TrainingTrajectoryError", "TestTrajectoryError", "TestVelocityError",
         "DistanceToGoal", "NumberReachedGoal", "GridFractionReachedGoal", "GridDTWD",
         "SweptErrorArea", "DivergedRollouts"]
COMMITTED = ("seds", "clfdm", "cvfp")
#: one change from the config each, for --sensitivity (seeds: the EM initialisations)
VARIANTS = [{"seed": 1}, {"seed": 2}, {"max_components": 6}, {"direction_weight": 20.0},
            {"lyapunov": "identity"}]
SENSITIVITY_SHAPES = ["Angle", "JShape"]
SENSITIVITY_SHOWN = ["TrainingTrajectoryError", "TestTrajectoryError", "DistanceToGoal",
                     "GridFractionReachedGoal", "GridDTWD"]


def _fit_timed(model, demos) -> tuple[float, float, object]:
    w0, c0 = time.perf_counter(), time.process_time()
    model.fit(demos)
    return time.perf_counter() - w0, time.process_time() - c0, model


def time_shape(shape: str, repeats: int) -> dict:
    """Interleaved fits of LPV-DS and SEDS on one shape's training set."""
    from lfdbench import registry
    from lfdbench.tasks.lasa import LASA

    task = LASA(shape=shape).load()
    demos = task.fit_sets()["main"]
    protos = {name: registry.make("method", name, method_config(name))
              for name in ("lpvds", "seds")}
    for proto in protos.values():
        proto.clone().fit(demos)  # warm-up
    wall = {name: [] for name in protos}
    cpu = {name: [] for name in protos}
    phases = {"mixture": [], "lyapunov": [], "program": []}
    last = None
    for _ in range(repeats):
        for name, proto in protos.items():
            w, c, model = _fit_timed(proto.clone(), demos)
            wall[name].append(w)
            cpu[name].append(c)
            if name == "lpvds":
                info = model.fit_info_
                phases["mixture"].append(info["mixture"]["seconds"])
                phases["lyapunov"].append(info["lyapunov"]["seconds"])
                phases["program"].append(sum(a["seconds"] for a in info["program"]["attempts"]))
                last = model
    med = {name: statistics.median(v) for name, v in wall.items()}
    return {"shape": shape, "task": task, "wall": wall, "cpu": cpu, "median": med,
            "median_cpu": {name: statistics.median(v) for name, v in cpu.items()},
            "ratio": med["lpvds"] / med["seds"],
            "phase_medians": {k: statistics.median(v) for k, v in phases.items()},
            "model": last}


def committed_metrics(shape: str) -> dict:
    """The committed lasa_all runs of a few methods on ``shape``: method -> metrics."""
    import pandas as pd

    path = REPO / "results" / "lasa_all" / "runs.csv"
    if not path.exists():
        return {}
    runs = pd.read_csv(path)
    out = {}
    for name in COMMITTED:
        row = runs[(runs.method == name) & (runs.task_id == f"lasa/{shape}-v2")]
        if len(row):
            out[name] = row.iloc[0].to_dict()
    return out


def _fmt(metric: str, v) -> str:
    if v is None or (isinstance(v, float) and v != v):
        return "-"
    if metric == "GridDTWD":
        v = float(v) / 1e4
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def sensitivity(shapes: list[str]) -> list[dict]:
    """Angle and JShape metrics for the config and for one change each."""
    from lfdbench import registry
    from lfdbench.tasks.lasa import LASA

    out = []
    for shape in shapes:
        task = LASA(shape=shape).load()
        demos = task.fit_sets()["main"]
        for change in [{}] + VARIANTS:
            model = registry.make("method", "lpvds", {**method_config("lpvds"), **change})
            start = time.perf_counter()
            model.fit(demos)
            out.append({"shape": shape, "change": ", ".join(f"{k}={v}" for k, v in change.items())
                        or "(config)", "fit_seconds": time.perf_counter() - start,
                        "K": model.fit_info_["n_components"],
                        "lmi": model.fit_info_["certificate"]["verified"],
                        "metrics": dict(task.evaluate({"main": model}).metrics)})
            print(shape, out[-1]["change"], out[-1]["K"], flush=True)
    return out


def to_markdown(rows: list[dict], meta: dict, sens: list[dict] | None = None) -> str:
    m = meta["machine"]
    lines = [
        "# LPV-DS fit time on LASA shapes (SEDS as the same-process reference)", "",
        f"Generated by `benchmarks/bench_lpvds.py` on {meta['date']}.", "",
        f"Machine: {m['cpu']}, {m['logical_cores']} logical cores, {m['platform']}; Python "
        f"{m['python']}, numpy {m['numpy']}, scipy {m['scipy']}, scikit-learn {m['scikit-learn']}, "
        f"cvxpy {meta['cvxpy']}, clarabel {meta['clarabel']}.",
        f"The machine was shared with other agents' work while this ran: load average (1 min) "
        f"before / after {meta['load_before']:.2f} / {meta['load_after']:.2f}; read the ratio "
        "(LPV-DS and SEDS fits interleaved, so the load hits both) rather than the seconds.", "",
        f"Configs: `method/lpvds` ({meta['params']['lpvds']}) and `method/seds` (constructor "
        f"defaults). Training set: LASA demonstrations {meta['train']} of each shape; "
        f"{meta['repeats']} fits of each after one untimed warm-up fit.", "",
        "| shape | LPV-DS median s | min | max | median CPU s | SEDS median s | LPV-DS / SEDS "
        "| K (BIC) | mixture s | P s | program s | solver | max eig(A_k^T P + P A_k) | LMI |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        info = r["model"].fit_info_
        w = r["wall"]["lpvds"]
        cert = info["certificate"]
        lines.append(
            f"| {r['shape']} | {r['median']['lpvds']:.3f} | {min(w):.3f} | {max(w):.3f} | "
            f"{r['median_cpu']['lpvds']:.3f} | {r['median']['seds']:.3f} | {r['ratio']:.2f} | "
            f"{info['n_components']} | {r['phase_medians']['mixture']:.3f} | "
            f"{r['phase_medians']['lyapunov']:.3f} | {r['phase_medians']['program']:.3f} | "
            f"{info['program']['solver_used']} ({info['program']['status']}) | "
            f"{cert['max_eig_lmi']:.3g} | {'holds' if cert['verified'] else 'VIOLATED'} |")
    lines += ["", "Phases: the BIC-selected mixture (EM for K = 1..15), P (SLSQP on the "
              "energy objective), the semidefinite program (cvxpy canonicalisation and solve). The "
              "LMI column is the post-fit numpy check on the last fit's parameters; the program "
              "asks for <= -1e-3.", ""]
    if any(r.get("metrics") for r in rows):
        lines += ["## Metrics (LASA protocol 1.1, harness integrator)", "",
                  "LPV-DS: the last fit above, evaluated here. SEDS, CLF-DM, CVF-P: the committed "
                  "`results/lasa_all` records of the same shape (seed 0), for context.", ""]
        for r in rows:
            lines += [f"### {r['shape']}", "",
                      "| metric | LPV-DS | " + " | ".join(c.upper() if c != "cvfp" else "CVF-P"
                                                      for c in COMMITTED) + " |",
                      "|---|---|" + "---|" * len(COMMITTED)]
            for k in SHOWN:
                name = "GridDTWD (x1e4 mm)" if k == "GridDTWD" else k
                lines.append(f"| {name} | {_fmt(k, r['metrics'].get(k))} | " + " | ".join(
                    _fmt(k, r["committed"].get(c, {}).get(k)) for c in COMMITTED) + " |")
            lines.append("")
    if sens:
        lines += ["## Sensitivity (one change from the config each; not used to pick the config)",
                  "", "| shape | change | K | LMI | fit s | " + " | ".join(
                      "GridDTWD (x1e4 mm)" if k == "GridDTWD" else k for k in SENSITIVITY_SHOWN)
                  + " |", "|---|---|---|---|---|" + "---|" * len(SENSITIVITY_SHOWN)]
        for r in sens:
            lines.append(f"| {r['shape']} | {r['change']} | {r['K']} | "
                         f"{'holds' if r['lmi'] else 'VIOLATED'} | {r['fit_seconds']:.2f} | "
                         + " | ".join(_fmt(k, r["metrics"].get(k)) for k in SENSITIVITY_SHOWN)
                         + " |")
        lines += ["", "The BIC picks K from EM runs whose k-means initialisation depends on the "
                  "seed, so the seed moves K and the errors: the reason lasa_modern runs LPV-DS "
                  "over seeds 0, 1, 2.", ""]
    return "\n".join(lines)


def main(argv=None) -> int:
    from importlib import metadata

    from lfdbench import atomic_write_text

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--shapes", nargs="+", default=SHAPES)
    parser.add_argument("--no-evaluate", dest="evaluate", action="store_false")
    parser.add_argument("--no-sensitivity", dest="sensitivity", action="store_false")
    parser.add_argument("--out", type=Path, default=REPO / "results" / "benchmarks")
    args = parser.parse_args(argv)

    load_before = os.getloadavg()[0]
    rows = []
    for shape in args.shapes:
        row = time_shape(shape, args.repeats)
        print(f"{shape}: lpvds median {row['median']['lpvds']:.3f} s, seds "
              f"{row['median']['seds']:.3f} s, ratio {row['ratio']:.2f}", flush=True)
        rows.append(row)
    load_after = os.getloadavg()[0]
    for row in rows:
        row["metrics"] = {}
        if args.evaluate:
            row["metrics"] = dict(row["task"].evaluate({"main": row["model"]}).metrics)
            row["committed"] = committed_metrics(row["shape"])
            print(row["shape"], json.dumps(row["metrics"], default=str), flush=True)
    sens = sensitivity(SENSITIVITY_SHAPES) if args.sensitivity else []
    meta = {"date": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
            "machine": machine(), "load_before": load_before, "load_after": load_after,
            "repeats": args.repeats, "train": list(rows[0]["task"].train),
            "params": {"lpvds": method_config("lpvds"), "seds": method_config("seds")},
            "cvxpy": metadata.version("cvxpy"), "clarabel": metadata.version("clarabel")}
    args.out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out / "lpvds_fit.md", to_markdown(rows, meta, sens))
    payload = {"meta": meta, "shapes": [
        {"shape": r["shape"], "wall": r["wall"], "cpu": r["cpu"], "median": r["median"],
         "ratio": r["ratio"], "phase_medians": r["phase_medians"],
         "fit_info_last": r["model"].fit_info_, "metrics": r["metrics"]} for r in rows],
        "sensitivity": sens}
    atomic_write_text(args.out / "lpvds_fit.json", json.dumps(payload, indent=2, default=str))
    print(f"wrote {args.out / 'lpvds_fit.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
