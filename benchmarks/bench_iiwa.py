"""Performance of the iiwa task: episodes, modulation, the IK map, forward kinematics.

Targets: a 20 s episode in at most 0.5 s wall (pybullet alone about 0.2 s);
the modulation at most 5 ms per control step; the IK map built in at most 3
minutes and 2 GB, then loaded from the cache (the task's issue); and (issue
#15) a 20 s episode with an obstacle in at most 0.4 s, each CVF-P fit of the
iiwa experiments (``iiwa_fig6``: SCS for 2500 iterations; ``iiwa_fig6_certified``:
Clarabel) in at most 1.5 s. Episode and fit targets are judged on CPU-time
medians (the machine is shared: wall time includes other jobs' turns); both
are printed, with each target met / not met.

- FK: largest link-frame position error against pybullet on random configurations.
- pybullet alone: connect, load the scene, 20 s of 50 Hz control with 5
  physics substeps at zero command, disconnect.
- Episodes: full pick-and-place episodes of each condition with the reference
  field (``DemoTrackingField``; the benchmark times the harness, not a
  method). Wall time is also given per 20 simulated seconds.
- Obstacle episodes: each also runs with the modulation in numpy (the code
  before the compiled kernels of ``tasks/iiwa/kernels.py``: the repulsion
  sum and the voxel bookkeeping), the two alternated in one process, and the
  two runs' trajectories compared.
- Modulation: the recorded joint states and obstacle positions of
  moving-obstacle episodes are replayed through a fresh
  :class:`ObstacleModulation`, timing voxel lookup + ``f + alpha h`` per step
  (compiled kernels, then numpy).
- Map: built in a fresh subprocess with an empty cache folder (wall time and
  peak resident memory of that process), then loaded from the cache in another.
- Fits: CVF-P with each iiwa experiment's method settings (read from
  ``conf/experiment/<name>.yaml``) on the pick and the place demonstrations.

Usage::

    python benchmarks/bench_iiwa.py [--repeats 7] [--builds 3] [--fit-repeats 3]

Writes ``results/benchmarks/iiwa.md`` and ``iiwa.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from lfdbench.records import machine_summary
from lfdbench import atomic_write_text

REPO = Path(__file__).resolve().parents[1]
TARGETS = {"episode_20s_wall_s": 0.5, "modulation_ms": 5.0, "map_build_s": 180.0, "map_build_gb": 2.0,
           "episode_obstacle_20s_cpu_s": 0.4, "fit_cpu_s": 1.5}
FIT_EXPERIMENTS = ("iiwa_fig6", "iiwa_fig6_certified")


def machine() -> dict:
    return machine_summary(('numpy', 'pybullet'))


def load_average() -> list[float] | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def summary(values) -> dict:
    v = sorted(float(x) for x in values)
    return {"median": statistics.median(v), "min": v[0], "max": v[-1], "n": len(v)}


# -- pieces -------------------------------------------------------------------
def fk_error(n: int = 200) -> dict:
    from lfdbench.tasks.iiwa.kinematics import pybullet_fk_error
    from lfdbench.tasks.iiwa.scene import data_path, iiwa_chain

    chain = iiwa_chain()
    q = np.random.default_rng(11).uniform(chain.lower, chain.upper, size=(n, 7))
    pos, rot = pybullet_fk_error(chain, q, data_path("kuka_iiwa/model.urdf"))
    t = time.perf_counter()
    chain.link_frames(np.random.default_rng(1).uniform(chain.lower, chain.upper, size=(10000, 7)))
    return {"configs": n, "max_position_error_m": pos, "max_rotation_error": rot,
            "fk_10000_configs_s": time.perf_counter() - t}


def pybullet_alone(repeats: int) -> dict:
    import pybullet as pb

    from lfdbench.tasks.iiwa.scene import HOME, Scene

    walls, cpus = [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        cid = pb.connect(pb.DIRECT)
        try:
            scene = Scene.load(cid, obstacle_radius=None, physics_dt=1 / 250)
            scene.reset_arm(HOME)
            for _ in range(1000):  # 20 s at 50 Hz
                pb.getJointStates(scene.arm, scene.joints, physicsClientId=cid)
                pb.setJointMotorControlArray(scene.arm, scene.joints, pb.VELOCITY_CONTROL,
                                             targetVelocities=[0.0] * 7, forces=[300.0] * 7,
                                             physicsClientId=cid)
                for _ in range(5):
                    pb.stepSimulation(physicsClientId=cid)
        finally:
            pb.disconnect(cid)
        walls.append(time.perf_counter() - t)
        cpus.append(time.process_time() - c)
    return {**summary(walls), "cpu": summary(cpus)}


def episodes(condition: str, repeats: int, cache_dir: str | None) -> tuple[dict, list]:
    """Episodes of one condition with the reference field, timed; with an obstacle each
    episode also runs with the modulation in numpy (the code before its kernels), the two
    alternated in this process (which goes first swaps from episode to episode), and the
    two runs' trajectories compared."""
    from lfdbench.tasks.iiwa import IiwaPickPlace
    from lfdbench.tasks.iiwa.modulation import compiled_kernels
    from lfdbench.tasks.iiwa.tracking import DemoTrackingField

    compiled_kernels()  # the task's preload: loaded before the episodes, as in a sweep worker
    task = IiwaPickPlace(condition=condition, n_episodes=repeats, cache_dir=cache_dir).load()
    models = {ph: DemoTrackingField().fit(d) for ph, d in task.fit_sets().items()}
    starts, crossings = task.start_states(0), task.crossing_times(0)
    mod = task.modulation_
    paths = (True, False) if mod is not None else (True,)  # compiled kernels, numpy
    for compiled in paths:  # warm-up
        if mod is not None:
            mod.compiled = compiled
        task.run_episode(models, starts[0], crossing_time=float(crossings[0]))

    def timed_episode(k, run):
        """Episode ``k``, its wall and CPU seconds (also per 20 simulated s) added to ``run``."""
        t, c = time.perf_counter(), time.process_time()
        ep, rec = task.run_episode(models, starts[k], crossing_time=float(crossings[k]))
        wall, cpu = time.perf_counter() - t, time.process_time() - c
        run["walls"].append(wall)
        run["sims"].append(ep["duration"])
        run["per20"].append(wall * 20.0 / ep["duration"])
        run["cpu20"].append(cpu * 20.0 / ep["duration"])
        run["records"].append((ep, rec))

    runs = {c: {"walls": [], "per20": [], "cpu20": [], "sims": [], "records": []} for c in paths}
    for k in range(repeats):
        for compiled in (paths if k % 2 == 0 else paths[::-1]):
            if mod is not None:
                mod.compiled = compiled
            timed_episode(k, runs[compiled])
    new = runs[True]
    if mod is not None:
        # the target's figures from the kernels alone, as a job runs them: alternated with
        # the numpy modulation, whose allocations slow the episode after it, a moving-obstacle
        # episode measured 0.42-0.45 s CPU per 20 s against 0.31 s alone
        mod.compiled = True
        timed = {"walls": [], "per20": [], "cpu20": [], "sims": [], "records": []}
        for k in range(repeats):
            timed_episode(k, timed)
    else:
        timed = new
    out = {"wall_s": summary(timed["walls"]), "simulated_s": summary(timed["sims"]),
           "wall_per_20s": summary(timed["per20"]), "cpu_per_20s": summary(timed["cpu20"]),
           "statuses": [ep["status"] for ep, _ in new["records"]]}
    if mod is not None:
        old = runs[False]
        out["numpy_modulation"] = {"wall_per_20s": summary(old["per20"]), "cpu_per_20s": summary(old["cpu20"]),
                            "statuses": [ep["status"] for ep, _ in old["records"]]}
        out["compiled_alternated"] = {"cpu_per_20s": summary(new["cpu20"])}
        out["numpy_vs_compiled"] = compare_episodes(old["records"], new["records"])
    return out, [(task, rec) for _, rec in new["records"]]


def compare_episodes(old: list, new: list) -> dict:
    """How far the same episodes run with the modulation in numpy and compiled drift apart: the
    largest joint-angle and command differences over the recorded steps, whether every
    episode ended the same way, and the largest relative change of its numbers."""
    same, dq, dcmd, rel = True, 0.0, 0.0, 0.0
    for (e0, r0), (e1, r1) in zip(old, new):
        same &= (e0["status"] == e1["status"] and e0["control_steps"] == e1["control_steps"]
                 and r0["q"].shape == r1["q"].shape)
        if r0["q"].shape == r1["q"].shape:
            dq = max(dq, float(np.abs(r0["q"] - r1["q"]).max()))
            dcmd = max(dcmd, float(np.abs(r0["command"] - r1["command"]).max()))
        for key in ("min_obstacle_clearance", "mean_joint_deviation", "max_joint_deviation",
                    "mean_tool_deviation", "max_tool_deviation", "completion_time"):
            a, b = e0.get(key), e1.get(key)
            if a is not None and b is not None and a != b:
                rel = max(rel, abs(a - b) / max(abs(a), abs(b)))
    return {"same_outcomes": bool(same), "max_abs_dq_rad": dq, "max_abs_dcommand": dcmd,
            "max_rel_episode_value": rel, "episodes": len(new)}


def modulation_per_step(recorded: list, compiled: bool = True) -> dict:
    from lfdbench.tasks.iiwa.modulation import ObstacleModulation

    steps, cpus, lookups = [], [], []
    for task, rec in recorded:
        base = task.modulation_
        mod = ObstacleModulation(base.ik_map, base.alpha, base.r, compiled=compiled)
        radius = float(task.obstacle_radius) + float(task.modulation_margin)
        f = np.zeros(7)
        for q, c in zip(rec["q"], rec["obstacle"]):
            t, tc = time.perf_counter(), time.thread_time()
            voxels = mod.voxels_of_ball(c, radius)
            mod(f, q, voxels)
            steps.append(time.perf_counter() - t)
            cpus.append(time.thread_time() - tc)
            lookups.append(len(voxels))
    ms, cpu = np.array(steps) * 1e3, np.array(cpus) * 1e3
    return {"steps": int(len(ms)), "median_ms": float(np.median(ms)), "p95_ms": float(np.percentile(ms, 95)),
            "max_ms": float(ms.max()), "mean_ms": float(ms.mean()),
            "cpu_median_ms": float(np.median(cpu)), "cpu_p95_ms": float(np.percentile(cpu, 95)),
            "cpu_max_ms": float(cpu.max()), "cpu_mean_ms": float(cpu.mean()),
            "obstacle_voxels_median": float(np.median(lookups))}


def experiment_settings(name: str) -> tuple[dict, dict]:
    """(method, task) overrides of ``conf/experiment/<name>.yaml``."""
    import yaml

    conf = yaml.safe_load((REPO / "conf" / "experiment" / f"{name}.yaml").read_text())
    return dict(conf.get("method") or {}), dict(conf.get("task") or {})


def fits(repeats: int) -> dict:
    """CPU and wall time of CVF-P fits with each iiwa experiment's settings, per phase."""
    from lfdbench.methods.polyfield.estimator import CVFP
    from lfdbench.tasks.iiwa import IiwaPickPlace

    out = {}
    for name in FIT_EXPERIMENTS:
        method, task_params = experiment_settings(name)
        sets = IiwaPickPlace(**task_params).load().fit_sets()
        res = {"settings": method}
        for phase, demos in sets.items():
            cpus, walls, solves, statuses = [], [], [], []
            for _ in range(repeats):
                t, c = time.perf_counter(), time.process_time()
                model = CVFP(**method).fit(demos)
                walls.append(time.perf_counter() - t)
                cpus.append(time.process_time() - c)
                solve = model.fit_info_.get("solve", {})
                solves.append(solve.get("solve_s", float("nan")))
                statuses.append(solve.get("status"))
            res[phase] = {"cpu_s": summary(cpus), "wall_s": summary(walls),
                          "solver_solve_s": summary(solves), "statuses": sorted(set(map(str, statuses)))}
            print(f"fit {name} {phase}: CPU {res[phase]['cpu_s']['median']:.2f} s, wall "
                  f"{res[phase]['wall_s']['median']:.2f} s ({res[phase]['statuses']})", flush=True)
        out[name] = res
    return out


def verdicts(r: dict) -> list[dict]:
    """Each target with the measured median and whether it is met."""
    rows = []
    e = r["episodes"]
    for cond in ("home", "noise_0.1"):
        rows.append({"target": f"20 s episode `{cond}`, wall", "limit": TARGETS["episode_20s_wall_s"],
                     "unit": "s", "value": e[cond]["wall_per_20s"]["median"]})
    for cond in ("obstacle_static", "obstacle_moving"):
        rows.append({"target": f"20 s episode `{cond}`, CPU", "limit": TARGETS["episode_obstacle_20s_cpu_s"],
                     "unit": "s", "value": e[cond]["cpu_per_20s"]["median"]})
    rows.append({"target": "modulation per control step, CPU", "limit": TARGETS["modulation_ms"], "unit": "ms",
                 "value": r["modulation"]["cpu_median_ms"]})
    rows.append({"target": "IK map build, wall", "limit": TARGETS["map_build_s"], "unit": "s",
                 "value": r["map"]["build_wall_s"]["median"]})
    rows.append({"target": "IK map build, peak memory", "limit": TARGETS["map_build_gb"], "unit": "GB",
                 "value": r["map"]["build_peak_rss_gb"]["median"]})
    for name, res in r.get("fits", {}).items():
        for phase in ("pick", "place"):
            rows.append({"target": f"fit `{name}` {phase}, CPU", "limit": TARGETS["fit_cpu_s"], "unit": "s",
                         "value": res[phase]["cpu_s"]["median"]})
    for row in rows:
        row["met"] = bool(row["value"] <= row["limit"])
    return rows


def child_build(cache: str) -> None:
    """In a fresh process: build the published map into ``cache``; print JSON."""
    import resource

    from lfdbench.tasks.iiwa import IiwaPickPlace

    t = time.perf_counter()
    task = IiwaPickPlace(condition="obstacle_static", cache_dir=cache).load()
    wall = time.perf_counter() - t
    info = task.map_info_
    print(json.dumps({"wall_s": wall, "build_s": info["build_seconds"], "built_now": info["built_now"],
                      "peak_rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6,
                      "n_configs": info["grid"]["n_configs"], "n_entries": info["n_entries"],
                      "map_bytes": info["bytes"], "n_occupied_voxels": info["n_occupied_voxels"],
                      "n_link_points": info["n_link_points"], "key": info["key"], "grid": info["grid"],
                      "voxel_size": info["voxel_size"]}))


def run_child(cache: str) -> dict:
    out = subprocess.run([sys.executable, __file__, "--child-build", cache], capture_output=True,
                         text=True, check=True, cwd=REPO)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=7, help="episodes per condition")
    ap.add_argument("--builds", type=int, default=3, help="fresh map builds")
    ap.add_argument("--fit-repeats", type=int, default=3, help="fits per experiment and phase")
    ap.add_argument("--child-build", help=argparse.SUPPRESS)
    ap.add_argument("--out", default=str(REPO / "results" / "benchmarks"))
    args = ap.parse_args(argv)
    if args.child_build:
        child_build(args.child_build)
        return
    started = datetime.now(timezone.utc).isoformat(timespec="seconds")
    report = {"machine": machine(), "started": started, "load_average_start": load_average(),
              "targets": TARGETS}
    tmp = Path(tempfile.mkdtemp(prefix="lfdbench-bench-iiwa-"))
    try:
        builds = []
        for i in range(args.builds):
            cache = tmp / f"build{i}"
            builds.append(run_child(str(cache)))
            print(f"map build {i + 1}/{args.builds}: {builds[-1]['wall_s']:.1f} s, "
                  f"{builds[-1]['peak_rss_gb']:.2f} GB", flush=True)
        loads = [run_child(str(tmp / "build0")) for _ in range(3)]
        assert not any(x["built_now"] for x in loads)
        report["map"] = {**{k: builds[0][k] for k in ("n_configs", "n_entries", "map_bytes",
                                                        "n_occupied_voxels", "n_link_points",
                                                        "key", "grid", "voxel_size")},
                         "build_wall_s": summary([b["wall_s"] for b in builds]),
                         "build_peak_rss_gb": summary([b["peak_rss_gb"] for b in builds]),
                         "load_from_cache_s": summary([x["wall_s"] for x in loads])}
        report["fk"] = fk_error()
        print("fk", report["fk"], flush=True)
        report["pybullet_alone_20s"] = pybullet_alone(args.repeats)
        print("pybullet alone", report["pybullet_alone_20s"], flush=True)
        report["episodes"] = {}
        recorded = []
        for condition in ("home", "noise_0.1", "obstacle_static", "obstacle_moving"):
            res, recs = episodes(condition, args.repeats, str(tmp / "build0"))
            report["episodes"][condition] = res
            if condition == "obstacle_moving":
                recorded = recs
            print(condition, "CPU per 20 s", res["cpu_per_20s"], res["statuses"], flush=True)
            if "numpy_modulation" in res:
                print(condition, "numpy modulation: CPU per 20 s", res["numpy_modulation"]["cpu_per_20s"],
                      res["numpy_vs_compiled"], flush=True)
        report["modulation"] = modulation_per_step(recorded)
        print("modulation", report["modulation"], flush=True)
        report["modulation_numpy"] = modulation_per_step(recorded, compiled=False)
        print("modulation, numpy", report["modulation_numpy"], flush=True)
        report["fits"] = fits(args.fit_repeats)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    report["load_average_end"] = load_average()
    report["verdicts"] = verdicts(report)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "iiwa.json", json.dumps(report, indent=1))
    atomic_write_text(out / "iiwa.md", markdown(report))
    print((out / "iiwa.md").read_text())
    print(f"machine: {report['machine']['cpu']}, {report['machine']['logical_cores']} logical cores; "
          f"load average {report['load_average_start']} -> {report['load_average_end']}")
    for v in report["verdicts"]:
        print(f"{'MET    ' if v['met'] else 'NOT MET'}  {v['target']}: median {v['value']:.3f} {v['unit']} "
              f"(target <= {v['limit']} {v['unit']})")


def markdown(r: dict) -> str:
    m, e, mod, fk = r["map"], r["episodes"], r["modulation"], r["fk"]
    pb = r["pybullet_alone_20s"]
    g = m["grid"]
    lines = [
        "# iiwa task: performance",
        "",
        f"Machine: {r['machine']['cpu']}, {r['machine']['logical_cores']} logical cores, "
        f"Python {r['machine']['python']}, numpy {r['machine']['numpy']}, pybullet {r['machine']['pybullet']}. "
        f"Started {r['started']}; load average {r['load_average_start']} at the start, "
        f"{r['load_average_end']} at the end (other jobs shared the machine).",
        "",
        "Medians (min-max) of the runs given; written by `benchmarks/bench_iiwa.py`.",
        "",
        "## Targets",
        "",
        "Episode and fit targets are judged on CPU-time medians (the machine is shared); an obstacle episode's figure is from a pass with the compiled modulation alone, as a job runs it (the numpy-against-kernels pair below alternates the two, which slows the episode after a numpy one).",
        "",
        "| target | median | limit | |",
        "|---|---|---|---|",
        *[f"| {v['target']} | {v['value']:.3f} {v['unit']} | {v['limit']} {v['unit']} | "
          f"{'met' if v['met'] else '**not met**'} |" for v in r["verdicts"]],
        "",
        "## Measures",
        "",
        "| measure | value | target |",
        "|---|---|---|",
        f"| 20 s episode, pybullet alone (scene + 1000 x 5 steps) | {pb['median']:.3f} s ({pb['cpu']['median']:.3f} s CPU; wall {pb['min']:.3f}-{pb['max']:.3f}, n={pb['n']}) | about 0.2 s |",
    ]
    for cond, res in e.items():
        w, c = res["wall_per_20s"], res["cpu_per_20s"]
        lines.append(f"| episode `{cond}`, per 20 simulated s: wall (CPU) | {w['median']:.3f} s "
                     f"({c['median']:.3f} s CPU; wall {w['min']:.3f}-{w['max']:.3f}, n={w['n']}; episodes of "
                     f"{res['simulated_s']['median']:.1f} s) | "
                     f"{'0.5 s wall' if not cond.startswith('obstacle') else '0.4 s CPU'} |")
    for cond, res in e.items():
        if "numpy_modulation" in res:
            old, cmp_ = res["numpy_modulation"]["cpu_per_20s"], res["numpy_vs_compiled"]
            new = res["compiled_alternated"]["cpu_per_20s"]
            lines.append(f"| episode `{cond}`, CPU per 20 simulated s: modulation by numpy (before) "
                         f"-> by the compiled kernels (now), alternated in this process | {old['median']:.3f} s -> "
                         f"{new['median']:.3f} s ({old['median'] / new['median']:.2f}x; numpy {old['min']:.3f}-"
                         f"{old['max']:.3f}, kernel {new['min']:.3f}-{new['max']:.3f}, n={new['n']}) | 0.4 s CPU |")
            lines.append(f"| the same episodes, numpy vs kernel: outcomes | "
                         f"{'the same statuses and step counts' if cmp_['same_outcomes'] else '**outcomes differ**'}; "
                         f"joint angles within {cmp_['max_abs_dq_rad']:.1e} rad, commands within "
                         f"{cmp_['max_abs_dcommand']:.1e} rad/s, clearances and deviations within "
                         f"{cmp_['max_rel_episode_value']:.1e} relative ({cmp_['episodes']} episodes) | - |")
    if "home" in e:
        home = e["home"]["cpu_per_20s"]["median"]
        lines.append(f"| what an obstacle adds now: CPU per 20 simulated s beyond the `home` episode (modulation, "
                     f"clearance queries, obstacle motion; `home`, {home:.3f} s, is about what an obstacle episode would cost with all of that free) | "
                     + ", ".join(f"`{c}` {res['cpu_per_20s']['median'] - home:+.3f} s" for c, res in e.items()
                                 if c.startswith("obstacle")) + " | - |")
    lines.append("| the same, CPU per 20 simulated s as a multiple of pybullet alone (same process; a yardstick "
                 "less sensitive to the machine's load) | "
                 + ", ".join(f"`{c}` {res['cpu_per_20s']['median'] / pb['cpu']['median']:.2f}x" for c, res in e.items())
                 + " | - |")
    lines += [
        f"| modulation per control step (voxel lookup + f + alpha h), moving obstacle, wall | "
        f"{mod['median_ms']:.3f} ms median, {mod['p95_ms']:.3f} ms p95, {mod['max_ms']:.2f} ms max "
        f"({mod['steps']} steps, {mod['obstacle_voxels_median']:.0f} obstacle voxels) | 5 ms |",
        f"| the same, CPU time of the step (no preemption by other jobs) | "
        f"{mod['cpu_median_ms']:.3f} ms median, {mod['cpu_p95_ms']:.3f} ms p95, {mod['cpu_max_ms']:.2f} ms max | 5 ms |",
        *([f"| the same steps by numpy (before the kernels), CPU | "
           f"{r['modulation_numpy']['cpu_median_ms']:.3f} ms median ({r['modulation_numpy']['cpu_mean_ms']:.3f} ms mean, "
           f"kernel {mod['cpu_mean_ms']:.3f} ms mean), {r['modulation_numpy']['cpu_p95_ms']:.3f} ms p95 | - |"]
          if "modulation_numpy" in r else []),
        f"| IK map build (fresh process, empty cache) | {m['build_wall_s']['median']:.1f} s "
        f"({m['build_wall_s']['min']:.1f}-{m['build_wall_s']['max']:.1f}, n={m['build_wall_s']['n']}) | 180 s |",
        f"| IK map build, peak resident memory | {m['build_peak_rss_gb']['median']:.2f} GB "
        f"({m['build_peak_rss_gb']['min']:.2f}-{m['build_peak_rss_gb']['max']:.2f}) | 2 GB |",
        f"| `task.load()` with the map in the cache (fresh process; arrays memory-mapped) | {m['load_from_cache_s']['median']:.3f} s | - |",
        f"| FK vs pybullet, largest link position error ({fk['configs']} random configs) | "
        f"{fk['max_position_error_m']:.2e} m (rotation entries {fk['max_rotation_error']:.1e}) | 1e-6 m |",
        f"| FK, 10,000 configurations vectorised | {fk['fk_10000_configs_s'] * 1e3:.1f} ms | - |",
        "",
        "## CVF-P fits of the iiwa experiments",
        "",
        "Three demonstrations per phase, each experiment's method settings; solver time as CVF-P records it.",
        "",
        "| experiment | settings | phase | CPU | wall | solver | status |",
        "|---|---|---|---|---|---|---|",
        *[f"| `{name}` | {', '.join(f'{k}={v}' for k, v in res['settings'].items())} | {ph} | "
          f"{res[ph]['cpu_s']['median']:.2f} s ({res[ph]['cpu_s']['min']:.2f}-{res[ph]['cpu_s']['max']:.2f}, "
          f"n={res[ph]['cpu_s']['n']}) | {res[ph]['wall_s']['median']:.2f} s | "
          f"{res[ph]['solver_solve_s']['median']:.2f} s | {', '.join(res[ph]['statuses'])} |"
          for name, res in r.get("fits", {}).items() for ph in ("pick", "place")],
        "",
        *[f"- `{name}` {ph}: the solver's own solve, {res[ph]['solver_solve_s']['median']:.2f} s, is "
          f"itself over the {TARGETS['fit_cpu_s']} s limit, so no change around the solver can meet "
          f"the target with these settings ({', '.join(f'{k}={v}' for k, v in res['settings'].items())}); "
          "it is the solver's floor for this program, not our overhead."
          for name, res in r.get("fits", {}).items() for ph in ("pick", "place")
          if res[ph]["solver_solve_s"]["median"] > TARGETS["fit_cpu_s"]],
        "",
        "## The published map",
        "",
        f"- joints {g['sampled_joints_1based']} on a {g['step']} rad grid ({' x '.join(str(v) for v in g['values_per_joint'][:4])} "
        f"= {g['n_configs']:,} configurations, {g['margin']} rad inside the limits), joints 5-7 at home;",
        f"- voxel {m['voxel_size']} m; links 1-7 sampled with {m['n_link_points']} points "
        f"(lattice 0.025 m inside the collision hulls, surface points, hull extremes);",
        f"- {m['n_entries']:,} (voxel, configuration) entries over {m['n_occupied_voxels']:,} occupied voxels, "
        f"{m['map_bytes'] / 1e6:.0f} MB on disk (memory-mapped when loaded); cache key `{m['key']}`.",
        "",
        "The paper sampled every joint at 0.1 rad (658,945 configurations); a 0.1 rad grid over joints 1-4 "
        "alone would be 6.35 M configurations (~16x this build), beyond the 3-minute / 2 GB budget here, "
        "hence 0.2 rad.",
        "",
        "Episode statuses (reference field): " + "; ".join(f"`{c}`: {', '.join(sorted(set(res['statuses'])))}"
                                                         for c, res in e.items()) + ".",
        "",
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    main()
