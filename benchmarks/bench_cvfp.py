"""Benchmark: CVF-P fit time and SDP size.

Run from the repository root::

    python benchmarks/bench_cvfp.py            # about two minutes
    python benchmarks/bench_cvfp.py --quick    # fewer repeats, no 7-D degree 3

Measures, with medians over repeated fits (a fresh estimator each time):

1. CVF-P on LASA Angle with the paper's Table 1 settings (degree 5, tau 1, M = I,
   the 4 training demonstrations), against the 0.05 s target, split into its
   parts (paths and loss, SDP assembly, solver set-up, solver iterations,
   independent certificate);
2. the same fit with other path parametrisations, through cvxpy's
   canonicalisation instead of the direct conic data, with SCS (the paper's
   solver), and a cvxpy DPP (Parameter) model compiled once and re-solved;
3. fit time and SDP size as the degree grows: d = 2..8 on Angle (2-D), and
   d = 1..3 on smooth synthetic 7-D joint trajectories (tau 0.1, the paper's
   pick-and-place setting).

Wall and process CPU time are both reported: the CPU time is what the fit
costs, the wall time also shows how busy the machine was (its load average is
recorded). Results go to ``results/benchmarks/cvfp_fit.md`` and ``.csv``.
"""

from __future__ import annotations

import argparse
import csv
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from lfdbench.records import machine_summary
from lfdbench import atomic_write_text

REPO = Path(__file__).resolve().parents[1]
OUT = REPO / "results" / "benchmarks"
TARGET_S = 0.05


# -- data --------------------------------------------------------------------------------------
def angle_demos():
    from lfdbench.tasks.lasa import LASA

    return LASA(shape="Angle").load().fit_sets()["main"]


def joint_demos(n_dims: int = 7, n_demos: int = 3, duration: float = 4.0, n_steps: int = 400,
                seed: int = 0):
    """Smooth synthetic joint-space reaches ending at the origin (radians, seconds).

    ``x(t) = a (1 - s)^3 + b sin(pi w s) (1 - s)^2`` with ``s = t / T`` and random
    ``a, b, w`` per joint: a start pose, a bump, zero velocity at the goal.
    """
    from lfdbench import Demonstration

    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, duration, n_steps)
    s = (t / duration)[:, None]
    demos = []
    for k in range(n_demos):
        a, b = rng.uniform(-1.0, 1.0, n_dims), rng.uniform(-0.5, 0.5, n_dims)
        w = rng.uniform(0.5, 1.5, n_dims)
        x = a * (1 - s) ** 3 + b * np.sin(np.pi * w * s) * (1 - s) ** 2
        xdot = (-3 * a * (1 - s) ** 2 + b * (np.pi * w * np.cos(np.pi * w * s) * (1 - s) ** 2
                                             - 2 * np.sin(np.pi * w * s) * (1 - s))) / duration
        demos.append(Demonstration(t, x, xdot, name=f"joint{k + 1}"))
    return demos


# -- measuring ---------------------------------------------------------------------------------
def machine() -> dict:
    return machine_summary(('numpy', 'cvxpy', 'clarabel', 'scs'))


def measure(make, demos, repeats: int) -> dict:
    """Fit ``make()`` on ``demos`` ``repeats`` times; medians of wall, CPU and the parts."""
    from lfdbench.errors import FitFailed

    walls, cpus, parts = [], [], {k: [] for k in ("paths_loss", "assembly", "solver_setup",
                                                  "solver_solve", "certificate")}
    model, status = None, "optimal"
    for _ in range(repeats):
        model = make()
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            model.fit(demos)
        except FitFailed as exc:
            status = exc.status
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
        info = model.fit_info_
        solve = info.get("solve", {})
        times = info.get("times", {})
        parts["paths_loss"].append(times.get("setup_s", np.nan))
        parts["assembly"].append(solve.get("build_s", 0.0) + solve.get("model_s", 0.0))
        parts["solver_setup"].append(solve.get("setup_s") or 0.0)
        parts["solver_solve"].append(solve.get("solve_s") or np.nan)
        parts["certificate"].append(times.get("certificate_s", np.nan))
    info = model.fit_info_
    solve = info.get("solve", {})
    cert = info.get("certificate", {}) or {}
    return {
        "status": status, "repeats": repeats,
        "wall_median_s": statistics.median(walls), "wall_min_s": min(walls),
        "cpu_median_s": statistics.median(cpus),
        **{f"{k}_median_s": float(np.nanmedian(v)) if np.any(np.isfinite(v)) else None
           for k, v in parts.items()},
        "n_pieces": info.get("n_pieces"), "path_max_error": info.get("path_max_error"),
        "n_coefficients": info.get("n_coefficients"),
        "iterations": solve.get("iterations"), "n_variables": solve.get("n_variables"),
        "n_equalities": solve.get("n_equalities"), "n_psd_blocks": solve.get("n_psd_blocks"),
        "psd_block_sizes": " ".join(f"{k}x{k}:{c}" for k, c in
                                    (solve.get("psd_block_sizes") or {}).items()),
        "certified_rate": cert.get("certified_rate"),
        "prop1_radius": (cert.get("tube_proposition1") or {}).get("epsilon"),
        "empirical_radius": (cert.get("tube_empirical") or {}).get("radius"),
        "verified": cert.get("verified"),
        "_model": model,
    }


def measure_dpp(demos, repeats: int) -> dict:
    """A cvxpy Parameter (DPP) model of the Angle program: compile once, then re-solve."""
    import cvxpy as cp

    from lfdbench.methods.polyfield import CVFP, sos

    model = CVFP().fit(demos)
    program = _angle_program(model, demos)
    t0 = time.perf_counter()
    problem, x, params = sos.cvxpy_problem(program, parametric=True)
    problem.solve(solver=cp.CLARABEL, **sos.DEFAULT_OPTIONS["CLARABEL"])
    first = time.perf_counter() - t0
    resolves, solver = [], []
    for k in range(repeats):
        for name, value in sos.cvxpy_parameter_values(program).items():
            params[name].value = value * (1 + 1e-9 * k)  # new data, same structure
        t0 = time.perf_counter()
        problem.solve(solver=cp.CLARABEL, **sos.DEFAULT_OPTIONS["CLARABEL"])
        resolves.append(time.perf_counter() - t0)
        solver.append(problem.solver_stats.solve_time)
    return {"first_solve_s": first, "resolve_median_s": statistics.median(resolves),
            "resolve_solver_median_s": statistics.median(solver), "status": problem.status}


def _angle_program(model, demos):
    """Rebuild the conic program a fitted CVF-P solved (for the DPP measurement)."""
    from lfdbench.methods.polyfield import sos
    from lfdbench.methods.polyfield.contraction import contraction_maps, path_degree_bound
    from lfdbench.methods.polyfield.loss import QuadraticLoss

    scale = model.field_.scale
    paths = [p.scaled(1.0 / scale) for p in model.paths_]
    basis = model.field_.basis
    n = basis.n_dims
    loss = QuadraticLoss.from_paths(basis, paths)
    form = sos.interval_sos_form(path_degree_bound(model.degree, model.path_degree), n)
    maps, offset = contraction_maps(basis, paths, model.metric_, model.tau, form.nodes)
    T = loss.whitening()
    P, q, const = loss.transformed(T).conic_objective()
    return sos.build_program(P, q, maps @ np.kron(T, np.eye(n)), offset, form,
                             loss_constant=const)


# -- report ------------------------------------------------------------------------------------
COLUMNS = ["section", "config", "n_dims", "degree", "path_degree", "n_pieces", "n_coefficients",
           "n_variables", "n_equalities", "n_psd_blocks", "psd_block_sizes", "iterations",
           "status", "verified", "wall_median_s", "wall_min_s", "cpu_median_s",
           "paths_loss_median_s", "assembly_median_s", "solver_setup_median_s",
           "solver_solve_median_s", "certificate_median_s", "certified_rate", "prop1_radius",
           "empirical_radius", "path_max_error", "repeats"]


def fmt(v, digits=3):
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.{digits}g}" if abs(v) < 1e4 else f"{v:.3e}"
    return str(v)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=15, help="fits per Angle measurement")
    parser.add_argument("--quick", action="store_true", help="fewer repeats, no 7-D degree 3")
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args(argv)
    sys.path.insert(0, str(REPO))
    from lfdbench.methods.polyfield import CVFP, VFP

    reps = 5 if args.quick else args.repeats
    few = 3 if args.quick else 5
    load_start = os.getloadavg()
    started = time.strftime("%Y-%m-%d %H:%M:%S")
    angle = angle_demos()
    joints = joint_demos()
    CVFP().fit(angle)  # warm imports and caches outside the timings
    rows = []

    def run(section, config, make, demos, repeats, **meta):
        res = measure(make, demos, repeats)
        model = res.pop("_model")
        rows.append({"section": section, "config": config, "n_dims": demos[0].n_dims,
                     "degree": model.degree, "path_degree": model.path_degree, **meta, **res})
        print(f"{section:10s} {config:38s} wall {res['wall_median_s']:.3f}s "
              f"cpu {res['cpu_median_s']:.3f}s it {res['iterations']} {res['status']}",
              flush=True)
        return model

    paper = run("angle", "paper settings (CVFP defaults)", CVFP, angle, reps)
    run("angle", "VF-P (same paths, least squares)", VFP, angle, reps)
    run("variants", "path_tol 0.04 (~2 mm)", lambda: CVFP(path_tol=0.04), angle, reps)
    run("variants", "path_tol 0.01 (~0.5 mm)", lambda: CVFP(path_tol=0.01), angle, few)
    run("variants", "quadratic pieces", lambda: CVFP(path_degree=2), angle, few)
    run("variants", "cubic pieces", lambda: CVFP(path_degree=3), angle, few)
    run("variants", "formulation cvxpy (canonicalised)", lambda: CVFP(formulation="cvxpy"),
        angle, few)
    run("variants", "SCS eps 1e-6 (direct)", lambda: CVFP(solver="SCS"), angle, 3)
    run("variants", "ridge 1e-6", lambda: CVFP(ridge=1e-6), angle, few)
    dpp = measure_dpp(angle, few)
    for d in range(2, 9):
        run("degree-2D", f"Angle d={d}", lambda d=d: CVFP(degree=d), angle,
            few if d <= 6 else 3)
    for d in (1, 2, 3):
        if args.quick and d == 3:
            continue
        run("degree-7D", f"synthetic joints d={d}, tau 0.1", lambda d=d: CVFP(degree=d, tau=0.1),
            joints, 3 if d < 3 else 2)
    run("degree-7D", "synthetic joints d=2, tau 0.1, ridge 1e-6",
        lambda: CVFP(degree=2, tau=0.1, ridge=1e-6), joints, 3)
    load_end = os.getloadavg()

    args.out.mkdir(parents=True, exist_ok=True)
    with open(args.out / "cvfp_fit.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=COLUMNS, extrasaction="ignore")
        writer.writeheader()
        for row in rows:
            writer.writerow({k: row.get(k) for k in COLUMNS})
    write_markdown(args.out / "cvfp_fit.md", rows, paper, dpp, machine(), started,
                   load_start, load_end, reps)
    print(f"wrote {args.out / 'cvfp_fit.md'} and .csv")
    return 0


def write_markdown(path, rows, paper, dpp, mach, started, load_start, load_end, reps):
    head = rows[0]
    info = paper.fit_info_
    cert = info["certificate"]
    met = head["wall_median_s"] <= TARGET_S
    lines = [
        "# CVF-P fit time and SDP size",
        "",
        f"Generated by `python benchmarks/bench_cvfp.py` on {started}.",
        "",
        f"Machine: {mach['cpu']}, {mach['logical_cores']} logical CPUs, {mach['platform']}; "
        f"Python {mach['python']}, numpy {mach['numpy']}, cvxpy {mach['cvxpy']}, "
        f"Clarabel {mach['clarabel']}, SCS {mach['scs']}. Load average (1, 5, 15 min) at start "
        f"{', '.join(f'{v:.1f}' for v in load_start)}, at end "
        f"{', '.join(f'{v:.1f}' for v in load_end)}: wall times include waiting for a busy "
        "machine, process CPU times do not.",
        "",
        "## Angle, paper settings (degree 5, tau 1, M = I, 4 training demonstrations)",
        "",
        f"- median wall **{head['wall_median_s']:.3f} s** (min {head['wall_min_s']:.3f} s), "
        f"median CPU {head['cpu_median_s']:.3f} s over {reps} fits; target {TARGET_S} s: "
        f"**{'met' if met else 'not met'}**; the paper reports 0.2 s with SCS.",
        f"- parts (medians): paths + loss {fmt(head['paths_loss_median_s'])} s, SDP assembly "
        f"{fmt(head['assembly_median_s'])} s, Clarabel set-up {fmt(head['solver_setup_median_s'])}"
        f" s, Clarabel iterations {fmt(head['solver_solve_median_s'])} s "
        f"({head['iterations']} iterations), certificate {fmt(head['certificate_median_s'])} s.",
        f"- SDP: {head['n_coefficients']} field coefficients, {head['n_pieces']} path pieces "
        f"(linear, max fit error {head['path_max_error']:.2f} mm), {head['n_variables']} "
        f"variables, {head['n_equalities']} equalities, {head['n_psd_blocks']} PSD blocks "
        f"({head['psd_block_sizes']}).",
        f"- certificate: verified {cert['verified']}; certified rate {cert['certified_rate']:.9f}"
        f" (tau = 1); SOS identity residual {cert['sos']['identity_residual_max']:.2e}, smallest "
        f"Gram eigenvalue {cert['sos']['gram_min_eig']:.2e}; max lambda(sym J + tau I) along "
        f"the fitted paths {cert['max_eig_path']:.2e}, along the raw samples "
        f"{cert['max_eig_samples']:.3g} (with tau/2: {cert['max_eig_samples_half_tau']:.3g}); "
        f"tube radius, Proposition 1 (rigorous K bound) {cert['tube_proposition1']['epsilon']:.3g}"
        f" mm, with sampled K {fmt(cert['tube_proposition1']['epsilon_sampled_K'])} mm, "
        f"empirical {cert['tube_empirical']['radius']:.3g} mm.",
        "",
        "## All measurements",
        "",
        "| section | config | n | d | p | pieces | variables | equalities | PSD blocks | it | "
        "status | wall s | CPU s | solver s | certificate s | tube Prop. 1 | tube empirical |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append("| " + " | ".join(fmt(r.get(k)) for k in (
            "section", "config", "n_dims", "degree", "path_degree", "n_pieces", "n_variables",
            "n_equalities", "psd_block_sizes", "iterations", "status", "wall_median_s",
            "cpu_median_s", "solver_solve_median_s", "certificate_median_s", "prop1_radius",
            "empirical_radius")) + " |")
    lines += [
        "",
        f"cvxpy DPP model of the Angle program (Parameters, compact matrix form): first solve "
        f"incl. compilation {dpp['first_solve_s']:.3f} s; re-solve with new data of the same "
        f"structure {dpp['resolve_median_s']:.3f} s (Clarabel's part "
        f"{dpp['resolve_solver_median_s']:.3f} s), status {dpp['status']}. A new data set "
        "changes the number of path pieces and hence the structure, so a fit pays the "
        "compilation; the plugin builds the conic data itself and hands it to the solver.",
        "",
        "Notes:",
        "- 'solver s' for the cvxpy formulation is Clarabel's own time; the rest of that fit's "
        "wall time is cvxpy's canonicalisation.",
        "- Tube radii are in data units (mm on Angle, rad for the joints): Proposition 1 with "
        "the rigorous coefficient bound on K, and the empirical radius (dense sampling, rate "
        "tau/2). Where the demonstrations leave the field undetermined (7-D, 3 demonstrations), "
        "the interior-point solution is steep off the paths; a small ridge picks a flatter one.",
        "- Gram blocks are (m + 1) n square with m about (d - 1) p / 2: linear path pieces "
        "(p = 1) keep them smallest, and Clarabel's cost per block grows steeply with its size, "
        "so linear pieces with more of them beat cubic pieces (see the variants).",
    ]
    atomic_write_text(path, "\n".join(lines) + "\n")


if __name__ == "__main__":
    raise SystemExit(main())
