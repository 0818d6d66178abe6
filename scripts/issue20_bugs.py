"""Reintroduce each bug that issue #20 found uncaught, one at a time, and run the tests that
must catch it; restore the file with ``git checkout -- FILE`` after each.

    python scripts/issue20_bugs.py            # all
    python scripts/issue20_bugs.py 3 7        # only bugs 3 and 7 (1-based)

Needs a clean work tree for the files it edits. Prints one line per bug: CAUGHT (the
selected tests failed) or MISSED, with the first failing test. Results: tests/MUTATIONS.md.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PROTO = "tests/test_protocol_conformance.py"
CERT = "tests/test_certificates.py"
INTEG = "tests/test_integrator_rules.py"
JOB = "tests/test_job_identity.py"

#: (what, file, old, new, tests)
BUGS = [
    ("test split shifted by one demonstration", "tasks/lasa/task.py",
     "self.test_ = [self.demos_[i - 1] for i in self.test]",
     "self.test_ = [self.demos_[i - 2] for i in self.test]", PROTO),
    ("training split shifted by one demonstration", "tasks/lasa/task.py",
     "self.train_ = [self.demos_[i - 1] for i in self.train]",
     "self.train_ = [self.demos_[i] for i in self.train]", PROTO),
    ("TestTrajectoryError averaged over the training demonstrations", "tasks/lasa/task.py",
     '"TestTrajectoryError": mean_of("trajectory_error", test)',
     '"TestTrajectoryError": mean_of("trajectory_error", train)', PROTO),
    ("grid over demonstration 7's bounding box", "tasks/lasa/task.py",
     "starts = grid_starts(first.x, self.grid_per_axis)",
     "starts = grid_starts(self.demos_[6].x, self.grid_per_axis)", PROTO),
    ("GridDTWD against demonstration 1 only", "tasks/lasa/task.py",
     "min_dtw_distance(traj.x, [d.x for d in self.demos_])",
     "min_dtw_distance(traj.x, [self.demos_[0].x])", PROTO),
    ("GridDTWD median over starts", "tasks/lasa/task.py",
     'metrics["GridDTWD"] = float(np.mean(grid_dtw))',
     'metrics["GridDTWD"] = float(np.median(grid_dtw))', PROTO),
    ("DistanceToGoal read at mid-trajectory", "tasks/lasa/task.py",
     '"distance_to_goal": float(np.linalg.norm(x_full[-1] - d.x[-1]))',
     '"distance_to_goal": float(np.linalg.norm(x_full[len(x_full) // 2] - d.x[-1]))', PROTO),
    ("DurationToGoal max instead of mean", "tasks/lasa/task.py",
     'metrics["DurationToGoal"] = float(np.mean(durations))',
     'metrics["DurationToGoal"] = float(np.max(durations))', PROTO),
    ("stopped reproduction padded with the goal", "tasks/lasa/task.py",
     "return (np.vstack([x, np.repeat(x[-1:], pad, axis=0)]),",
     "return (np.vstack([x, np.zeros((pad, x.shape[1]))]),", PROTO),
    ("DivergedRollouts ignoring the long rollouts", "tasks/lasa/task.py",
     "+ sum(v[\"status\"] in (\"diverged\", \"nonfinite\", \"solver_failed\")\n"
     "                           for v in details[\"long\"].values()))",
     "+ 0 * sum(v[\"status\"] in (\"diverged\", \"nonfinite\", \"solver_failed\")\n"
     "                           for v in details[\"long\"].values()))", PROTO),
    # (the shipped config task/lasa is generated from the class default: bug 11 covers it)
    ("10 mm goal ball as the class default", "tasks/lasa/task.py",
     "goal_radius: float = 1.0", "goal_radius: float = 10.0", PROTO),
    ("CVF-P verified without the sampled eigenvalue check", "methods/polyfield/certificate.py",
     'out["certified_rate"] >= (1.0 - RATE_TOLERANCE) * tau and\n'
     '                               out["max_eig_path"] <= RATE_TOLERANCE * tau)',
     'out["certified_rate"] >= (1.0 - RATE_TOLERANCE) * tau)', CERT),
    ("certified rate not divided by lambda_min(M)", "methods/polyfield/certificate.py",
     'min(lower, 0.0) / out["metric_min_eig"]', "min(lower, 0.0)", CERT),
    ("SEDS post-fit check accepts a positive eigenvalue (threshold)", "methods/gmr/seds.py",
     "satisfied = bool(np.all(max_eig_sym < 0)", "satisfied = bool(np.all(max_eig_sym < 1e-2)", CERT),
    ("SEDS post-fit check accepts a positive eigenvalue (smallest, not largest)",
     "methods/gmr/seds.py",
     "max_eig_sym = np.array([np.linalg.eigvalsh(s).max() for s in sym])",
     "max_eig_sym = np.array([np.linalg.eigvalsh(s).min() for s in sym])", CERT),
    ("SEDS SLSQP constraint allows a positive eigenvalue", "methods/gmr/seds.py",
     "c = (-lam - margin).ravel()", "c = (-lam + margin).ravel()", CERT),
    ("integrator counts a goal on/after a diverged sample (settle)", "lfdbench/integrate.py",
     "inside = np.linalg.norm(S[r, :n_ok] - self.goal, axis=1) <= self.goal_radius",
     "inside = np.linalg.norm(np.nan_to_num(S[r, :m]) - self.goal, axis=1) <= self.goal_radius",
     INTEG),
    # (dropping only "k_goal <= k_bad" is an equivalent mutant: inside[] stops at k_bad)
    ("finalize_trajectory looks for the goal past the diverged sample", "lfdbench/integrate.py",
     "inside = dist[:k_bad] <= goal_radius", "inside = dist <= goal_radius", INTEG),
    ("explicit-solver budget 200", "lfdbench/integrate.py",
     "max_evals: int = 2000", "max_evals: int = 200", INTEG),
    ("explicit-solver budget 20000", "lfdbench/integrate.py",
     "max_evals: int = 2000", "max_evals: int = 20000", INTEG),
    ("retry_failed=true ignored", "lfdbench/runner.py",
     'rerun_failed = job_cfg.get("retry_failed", False) and existing["status"] == "failed"',
     "rerun_failed = False", JOB),
    ("force=true ignored (extra, not in the issue)", "lfdbench/runner.py",
     'if existing is None or job_cfg.get("force", False):',
     "if existing is None:", JOB),
    ("integrator settings left out of the job identity", "lfdbench/runner.py",
     'IDENTITY_KEYS = ("method", "task", "seed", "integrator")',
     'IDENTITY_KEYS = ("method", "task", "seed")', JOB),
]


def run(index: int) -> tuple[bool, str]:
    what, rel, old, new, tests = BUGS[index]
    path = REPO / rel
    text = path.read_text()
    assert text.count(old) == 1, f"bug {index + 1} ({what}): pattern found {text.count(old)} times"
    path.write_text(text.replace(old, new))
    try:
        env = dict(os.environ, MPLBACKEND="Agg")
        out = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                              tests], cwd=REPO, capture_output=True, text=True, env=env)
        failed = [ln.split(" ")[1] for ln in out.stdout.splitlines() if ln.startswith("FAILED")]
        return out.returncode != 0, (" ".join(f.split("::")[-1] for f in failed) if failed
                                     else out.stdout.strip().splitlines()[-1])
    finally:
        subprocess.run(["git", "checkout", "--", rel], cwd=REPO, check=True)


def main(argv):
    picks = [int(a) - 1 for a in argv] or range(len(BUGS))
    missed = 0
    for i in picks:
        caught, first = run(i)
        missed += not caught
        print(f"{i + 1:2d} {'CAUGHT' if caught else 'MISSED'}  {BUGS[i][0]}  [{BUGS[i][1]}]  {first}",
              flush=True)
    return 1 if missed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
