"""Benchmark: CVF-P's fit-time targets of issue #15, each printed as met / not met, and the
levers tried, each measured alone against its baseline in the same process.

Run from the repository root (about 3 minutes on 2 shared cores; ``--quick`` skips 7-D
degree 4 and uses fewer repeats)::

    python benchmarks/bench_cvfp_targets.py

Targets (process CPU medians, a fresh estimator per fit, the certificate checked every fit):

- CVF-P Angle (degree 5, tau 1, 4 demonstrations) <= 0.05 s, and <= 0.1x the same program
  modelled in cvxpy and solved by Clarabel (``formulation="cvxpy"``), the two alternated in
  this run; also the first fit in a fresh process (imports apart);
- synthetic 7-D joint reaches (``bench_cvfp.joint_demos``, tau 0.1): degree 2 <= 0.4 s,
  degree 3 <= 2 s, degree 4 solves and certifies in <= 30 s (with ridge 1e-6, recorded).

Levers: pairs (baseline, variant) fitted alternately; the table gives both CPU medians, their
ratio, the iterations and how far the variant moves the fit (loss, coefficients, certified
rate): a lever that moves them changes CVF-P's numbers.

Writes ``results/benchmarks/cvfp_targets.md`` and ``.json`` (atomically).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))
OUT = REPO / "results" / "benchmarks"
COMMAND = "python benchmarks/bench_cvfp_targets.py"


def fit_once(make, demos):
    """One fit: (CPU s, model); a FitFailed is kept on the model's fit_info_."""
    from lfdbench.errors import FitFailed

    model = make()
    c0 = time.process_time()
    try:
        model.fit(demos)
    except FitFailed as exc:
        model.fit_info_ = {**(getattr(model, "fit_info_", {}) or {}), "failed": exc.status}
    return time.process_time() - c0, model


def solver_seconds(model) -> float | None:
    """The solver's own ``solve()`` call in a fit (wall seconds; one thread, see
    ``sos.DEFAULT_OPTIONS``): what is left of a fit with no work of ours around it."""
    return (model.fit_info_.get("solve") or {}).get("solve_s")


def summary(cpus, model, solver_s=()) -> dict:
    info = model.fit_info_
    solve, cert = info.get("solve", {}), info.get("certificate", {}) or {}
    solver_s = [t for t in solver_s if t is not None]
    return {"cpu_median_s": statistics.median(cpus), "cpu_all_s": cpus,
            "solver_solve_median_s": statistics.median(solver_s) if solver_s else None,
            "iterations": solve.get("iterations"), "status": solve.get("status"),
            "failed": info.get("failed"), "verified": cert.get("verified"),
            "certified_rate": cert.get("certified_rate"), "loss": info.get("loss"),
            "n_psd_blocks": solve.get("n_psd_blocks"), "sos_form": solve.get("sos_form"),
            "solve_s": solve.get("solve_s"), "certificate_s": info.get("times", {}).get(
                "certificate_s")}


def paired(make_a, make_b, demos, repeats):
    """Fit a and b alternately ``repeats`` times each; their summaries and how b moves the fit."""
    ca, cb, sa, sb = [], [], [], []
    for _ in range(repeats):
        t, ma = fit_once(make_a, demos)
        ca.append(t)
        sa.append(solver_seconds(ma))
        t, mb = fit_once(make_b, demos)
        cb.append(t)
        sb.append(solver_seconds(mb))
    a, b = summary(ca, ma, sa), summary(cb, mb, sb)
    moved = {}
    if a["loss"] is not None and b["loss"] is not None:
        X = np.vstack([d.x for d in demos])
        va, vb = ma.predict(X), mb.predict(X)
        moved = {"loss_rel": abs(b["loss"] - a["loss"]) / abs(a["loss"]),
                 "field_at_data_rel": float(np.abs(vb - va).max() / np.abs(va).max()),
                 "coef_rel": float(np.abs(mb.field_.coef - ma.field_.coef).max()
                                   / np.abs(ma.field_.coef).max())}
    return a, b, moved


def first_fit_in_fresh_process() -> dict:
    """CPU of importing, loading Angle, the first and the second fit, in a new interpreter."""
    code = (
        "import time, json; c0 = time.process_time()\n"
        "from lfdbench.methods.polyfield import CVFP\n"
        "from lfdbench.tasks.lasa import LASA\n"
        "demos = LASA(shape='Angle').load().fit_sets()['main']\n"
        "c1 = time.process_time(); CVFP().fit(demos); c2 = time.process_time()\n"
        "CVFP().fit(demos); c3 = time.process_time()\n"
        "print(json.dumps({'imports_and_load_s': c1 - c0, 'first_fit_s': c2 - c1,"
        " 'second_fit_s': c3 - c2}))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=REPO)
    return json.loads(out.stdout.strip().splitlines()[-1])


def cone_floor(sizes, repeats) -> dict:
    """Clarabel on a decoupled program with the same PSD cones (no coefficients, no equalities):
    the per-cone cost of an iteration, a floor for any program with these blocks."""
    import clarabel
    import scipy.sparse as sp

    from lfdbench.methods.polyfield.sos import matrix_to_svec

    q = np.concatenate([matrix_to_svec(np.eye(k)) for k in sizes])
    b = -np.concatenate([matrix_to_svec(0.5 * np.eye(k) + 0.1 * np.ones((k, k))) for k in sizes])
    N = len(q)
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    cpus, iters = [], None
    for _ in range(repeats):
        solver = clarabel.DefaultSolver(sp.csc_matrix((N, N)), q, -sp.identity(N, format="csc"),
                                        b, [clarabel.PSDTriangleConeT(k) for k in sizes],
                                        settings)
        c0 = time.process_time()
        sol = solver.solve()
        cpus.append(time.process_time() - c0)
        iters = int(sol.iterations)
    med = statistics.median(cpus)
    return {"n_cones": len(sizes), "solve_cpu_median_s": med, "iterations": iters,
            "per_iteration_s": med / iters, "per_cone_iteration_us": 1e6 * med / iters / len(sizes)}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args(argv)
    from bench_cvfp import angle_demos, joint_demos, machine

    from lfdbench.methods.polyfield import CVFP

    reps = 5 if args.quick else 11
    load_start, started = os.getloadavg(), time.strftime("%Y-%m-%d %H:%M:%S")
    fresh = first_fit_in_fresh_process()
    angle, joints = angle_demos(), joint_demos()
    CVFP().fit(angle)
    CVFP(formulation="cvxpy").fit(angle)  # cvxpy's imports outside the timings
    targets, levers = [], []

    def target(name, value, limit, note=""):
        met = value is not None and value <= limit
        targets.append({"target": name, "value": value, "limit": limit, "met": met,
                        "note": note})
        print(f"TARGET {name}: {value if value is None else round(value, 4)} "
              f"(<= {limit}) {'met' if met else 'NOT met'} {note}", flush=True)

    def lever(name, where, make_a, make_b, demos, repeats):
        a, b, moved = paired(make_a, make_b, demos, repeats)
        row = {"lever": name, "where": where, "base": a, "variant": b, "moved": moved,
               "ratio": b["cpu_median_s"] / a["cpu_median_s"]}
        levers.append(row)
        print(f"LEVER {name} ({where}): {a['cpu_median_s']:.4f} -> {b['cpu_median_s']:.4f} s "
              f"({row['ratio']:.2f}x), it {a['iterations']} -> {b['iterations']}, moved "
              f"{ {k: f'{v:.1e}' for k, v in moved.items()} }", flush=True)
        return a, b

    # -- Angle: fits alone (alternated with cvxpy's, whose allocations slow the fits after
    # them, a direct fit measures about 1.5x its time alone), then the ratio, alternated
    cpus, solver, model = [], [], None
    for _ in range(reps):
        t, model = fit_once(CVFP, angle)
        cpus.append(t)
        solver.append(solver_seconds(model))
    alone = summary(cpus, model, solver)
    target("Angle d=5 fit CPU median (s)", alone["cpu_median_s"], 0.05,
           f"verified {alone['verified']}, {alone['iterations']} iterations")
    direct, modelled = lever("formulation cvxpy (the same program through cvxpy + Clarabel)",
                             "Angle d=5", CVFP, lambda: CVFP(formulation="cvxpy"), angle, reps)
    target("Angle d=5: direct / cvxpy+Clarabel (same program, alternated)",
           direct["cpu_median_s"] / modelled["cpu_median_s"], 0.1,
           f"cvxpy+Clarabel {modelled['cpu_median_s']:.4f} s, direct {direct['cpu_median_s']:.4f} s")
    # -- 7-D
    floors = [floor_row("Angle d=5 fit", alone, 0.05)]
    floors.append({**floor_row("Angle d=5: direct / cvxpy+Clarabel (alternated)", direct, 0.1),
                   "fit_s": direct["cpu_median_s"] / modelled["cpu_median_s"],
                   "solver_s": direct["solver_solve_median_s"] / modelled["cpu_median_s"]})
    # (degree, limit, extra settings, the case's name; a floor row for the unmet degree 3)
    cases = ((2, 0.4, {}, "7-D d=2 fit"), (3, 2.0, {}, "7-D d=3 fit"),
             (3, 2.0, {"ridge": 1e-6}, "7-D d=3 with ridge 1e-6 (the iiwa experiments' ridge)"))
    for d, limit, extra, case in cases:
        cpus, solver, model = [], [], None
        for _ in range(3 if d == 2 else 2):
            t, model = fit_once(lambda: CVFP(degree=d, tau=0.1, **extra), joints)
            cpus.append(t)
            solver.append(solver_seconds(model))
        s = summary(cpus, model, solver)
        settings = ("(not the default settings)" if extra else s["sos_form"])
        target(f"{case}{', ' if extra else ' '}CPU median (s)", s["cpu_median_s"], limit,
               f"verified {s['verified']}, {s['iterations']} iterations"
               f"{' ' if extra else ', '}{settings}")
        if d == 3:
            floors.append(floor_row(case, s, limit))
    if not args.quick:
        t, model = fit_once(lambda: CVFP(degree=4, tau=0.1, ridge=1e-6), joints)
        s = summary([t], model)
        target("7-D d=4 (ridge 1e-6) solves and certifies, CPU (s)",
               t if s["verified"] else None, 30.0,
               f"verified {s['verified']}, {s['iterations']} iterations, status {s['status']}")
    # -- levers, one at a time
    lever("vertex form off -> on (Gram form is the baseline)", "7-D d=2",
          lambda: _gram(CVFP(degree=2, tau=0.1)), lambda: CVFP(degree=2, tau=0.1), joints, 3)
    lever("vertex form off -> on", "Angle d=2", lambda: _gram(CVFP(degree=2)),
          lambda: CVFP(degree=2), angle, reps)
    lever("Clarabel iterative refinement off", "Angle d=5", CVFP,
          lambda: CVFP(solver_options={"iterative_refinement_enable": False}), angle, reps)
    lever("Clarabel tolerances 1e-5 (gap abs/rel, feas)", "Angle d=5", CVFP,
          lambda: CVFP(solver_options={"tol_gap_abs": 1e-5, "tol_gap_rel": 1e-5,
                                       "tol_feas": 1e-5}), angle, reps)
    lever("both of the above", "Angle d=5", CVFP,
          lambda: CVFP(solver_options={"tol_gap_abs": 1e-5, "tol_gap_rel": 1e-5,
                                       "tol_feas": 1e-5, "iterative_refinement_enable": False}),
          angle, reps)
    lever("path_tol 0.02 -> 0.04 (fewer pieces)", "Angle d=5", CVFP,
          lambda: CVFP(path_tol=0.04), angle, reps)
    _, together = lever(
        "tolerances 1e-5, iterative refinement off and path_tol 0.04 together", "Angle d=5",
        CVFP, lambda: CVFP(path_tol=0.04, solver_options={
            "tol_gap_abs": 1e-5, "tol_gap_rel": 1e-5, "tol_feas": 1e-5,
            "iterative_refinement_enable": False}), angle, reps)
    floors.append({**floor_row("Angle d=5 fit, the three number-moving levers together",
                               together, 0.05), "moves_numbers": True})
    lever("Clarabel direct_solve_method faer (1 thread)", "Angle d=5", CVFP,
          lambda: CVFP(solver_options={"direct_solve_method": "faer", "max_threads": 1}),
          angle, reps)
    lever("Clarabel direct_solve_method faer (1 thread)", "7-D d=2",
          lambda: CVFP(degree=2, tau=0.1),
          lambda: CVFP(degree=2, tau=0.1, solver_options={"direct_solve_method": "faer",
                                                          "max_threads": 1}), joints, 3)
    for row in floors:
        print(f"FLOOR {row['target']}: fit {row['fit_s']:.4g}, the solver's own solve "
              f"{row['solver_s']:.4g} (limit {row['limit']})", flush=True)
    floor = cone_floor([6, 4] * 47, reps)
    floor["by_size"] = {k: cone_floor([k] * 47, reps)["per_cone_iteration_us"]
                        for k in (2, 4, 6, 8, 10)}
    print(f"FLOOR Clarabel, 94 decoupled PSD cones (6x6, 4x4): {floor}", flush=True)
    load_end = os.getloadavg()
    mach = machine()
    from lfdbench import atomic_write_text

    args.out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out / "cvfp_targets.json", json.dumps(
        {"command": COMMAND, "started": started, "machine": mach, "load_start": load_start,
         "load_end": load_end, "fresh_process": fresh, "targets": targets, "levers": levers,
         "cone_floor": floor, "solver_floors": floors}, indent=1, default=str) + "\n")
    _write_markdown(args.out / "cvfp_targets.md", targets, levers, floor, floors, fresh, mach,
                    started, load_start, load_end, reps)
    print(f"wrote {args.out / 'cvfp_targets.md'} and .json")
    return 0


def _gram(model):
    model._vertex_form = False
    return model


def floor_row(target: str, fit: dict, limit: float) -> dict:
    """A target beside the part of its fit no change of ours can remove: the solver's solve."""
    return {"target": target, "limit": limit, "fit_s": fit["cpu_median_s"],
            "solver_s": fit["solver_solve_median_s"], "iterations": fit["iterations"],
            "moves_numbers": False}


def _write_markdown(path, targets, levers, floor, floors, fresh, mach, started, load_start, load_end,
                    reps):
    from lfdbench import atomic_write_text

    def f(v, d=3):
        if v is None:
            return "-"
        return f"{v:.{d}g}" if isinstance(v, float) else str(v)

    lines = [
        "# CVF-P fit-time targets (issue #15) and the levers tried",
        "",
        f"Generated by `{COMMAND}` on {started}. Machine: {mach['cpu']}, "
        f"{mach['logical_cores']} logical CPUs, {mach['platform']}; Python {mach['python']}, "
        f"numpy {mach['numpy']}, cvxpy {mach['cvxpy']}, Clarabel {mach['clarabel']}. Load "
        f"average (1, 5, 15 min) at start {', '.join(f'{v:.1f}' for v in load_start)}, at end "
        f"{', '.join(f'{v:.1f}' for v in load_end)}. Process CPU medians ({reps} fits on Angle, "
        "fewer in 7-D), a fresh estimator per fit, the independent certificate checked on "
        "every fit. On a shared 2-core machine the CPU times are inflated by the other load "
        "(caches, hyper-threads): compare the ratios measured in the same run.",
        "",
        "## Targets",
        "",
        "| target | measured | limit | met | notes |",
        "|---|---|---|---|---|",
    ]
    for t in targets:
        lines.append(f"| {t['target']} | {f(t['value'], 4)} | {t['limit']} | "
                     f"{'**met**' if t['met'] else '**not met**'} | {t['note']} |")
    lines += [
        "",
        "## The solver's own solve under each target",
        "",
        "The part of a fit that no change on lfdbench's side (paths, assembling the program, "
        "the certificate) can remove while the program and the solver stay what they are: "
        "Clarabel's `solve()` alone (wall seconds on one thread, medians over the same fits; "
        "the ratio row divides by the cvxpy fit).",
        "",
        "| target | fit | solver's solve | rest of the fit | iterations | limit | "
        "the solver's solve alone is over the limit | moves CVF-P's numbers |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in floors:
        lines.append(f"| {r['target']} | {f(r['fit_s'], 4)} | {f(r['solver_s'], 4)} | "
                     f"{f(r['fit_s'] - r['solver_s'], 3)} | {r['iterations']} | {r['limit']} | "
                     f"{'yes' if r['solver_s'] > r['limit'] else 'no'} | "
                     f"{'yes' if r['moves_numbers'] else 'no'} |")
    lines += [
        "",
        "Where the solver's solve alone is over the limit, the target is below what Clarabel "
        "needs for this program: meeting it takes another program (fewer pieces, looser "
        "tolerances: the number-moving levers, whose row above has all three together) or "
        "another solver (SCS, the other open-source one our direct interface drives, took "
        "8-36x Clarabel's time when #15 was opened).",
        "",
        f"First fit in a fresh process (CPU): imports and loading Angle "
        f"{fresh['imports_and_load_s']:.3f} s, first fit {fresh['first_fit_s']:.3f} s, second "
        f"fit {fresh['second_fit_s']:.3f} s: the first fit pays one-time costs (Clarabel's and "
        "scipy's first calls, cached tables), so a fit time is a warm one.",
        "",
        "## Levers, each against its baseline (alternated, same process)",
        "",
        "| lever | where | base CPU s | variant CPU s | ratio | iterations | PSD blocks | "
        "loss moved (rel) | field at data moved (rel) | certified rate (variant) | verified |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in levers:
        a, b, m = r["base"], r["variant"], r["moved"]
        lines.append(
            f"| {r['lever']} | {r['where']} | {f(a['cpu_median_s'], 4)} | "
            f"{f(b['cpu_median_s'], 4)} | {r['ratio']:.2f} | {a['iterations']} -> "
            f"{b['iterations']} | {a['n_psd_blocks']} -> {b['n_psd_blocks']} | "
            f"{f(m.get('loss_rel'), 2)} | {f(m.get('field_at_data_rel'), 2)} | "
            f"{f(b['certified_rate'], 7)} | {a['verified']} / {b['verified']} |")
    lines += [
        "",
        f"Floor: Clarabel on a decoupled program with Angle's 94 PSD cones (47 of 6x6, 47 of "
        f"4x4; no coefficients, no equalities) takes {floor['per_iteration_s'] * 1e3:.2f} ms CPU "
        f"per iteration ({floor['per_cone_iteration_us']:.0f} us per cone per iteration, "
        f"{floor['iterations']} iterations; alone, per cone per iteration: "
        + ", ".join(f"{k}x{k} {v:.0f} us" for k, v in floor.get("by_size", {}).items())
        + f"). Angle's program takes 15 iterations, so its cones "
        f"alone cost about {15 * floor['per_iteration_s'] * 1e3:.0f} ms whatever the rest "
        "does; the contraction condition is of degree 4 in t along each linear piece, where "
        "two pieces cannot share a Dette-Studden block (unlike degree 2, see the vertex form).",
        "",
        "Adopted: the vertex form (exact: the same feasible set; on by default for Clarabel "
        "where the SOS degree is <= 1, off for SCS, whose residuals it moves into the blocks) "
        "and the pruned certificate eigenvalues (bit-identical certificates). Not adopted, as "
        "they move CVF-P's numbers: the looser Clarabel tolerances, iterative refinement off "
        "and a coarser path_tol (each measured above; pass them as solver_options / path_tol "
        "to use them, recorded in the run record like any parameter).",
    ]
    atomic_write_text(path, "\n".join(lines) + "\n")


if __name__ == "__main__":
    raise SystemExit(main())
