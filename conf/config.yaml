# lfdbench: one job = one method on one task. Sweep with -m, e.g.
#   lfdbench -m method=vfp,cvfp task=lasa task.shape=Angle,GShape
defaults:
  - method: vfp
  - task: lasa
  - override hydra/sweeper: lfdbench  # Hydra's basic sweeper minus a redundant check (hydra_plugins/lfdbench_launcher/sweeper.py)
  - _self_

# Part of a job's identity (and of its folder's hash):
seed: 0
integrator:            # harness integrator for field-based methods (scipy OdeSolver, stepped by lfdbench)
  method: RK45
  rtol: 1.0e-6
  atol: 1.0e-6
  windows: 30          # the unit of the evaluation budgets below (no window's samples are ever dropped)
  max_evals: 2000      # field evaluations per window before the explicit solver counts as stalled
  fallback: bdf        # a start that stalls it: bdf (implicit BDF from its last accepted state, recorded), radau, or none (solver_failed there)
  fallback_max_evals: 10000  # the same limit for the BDF fallback
  fallback_tol_factor: 1.0e-3  # the fallback runs at rtol and atol times this

# Execution only (do not change results):
name: ${lfd_default_name:}  # outputs go to ${output_root}/${name}/<job id>; default: <method>__<task id> for a run, the experiment or "sweep" for a sweep
output_root: outputs
force: false           # rerun jobs that already have a complete run.json
retry_failed: false    # rerun jobs whose record says failed
timeout_s: 1800        # per-job wall-clock limit; 0 runs in-process without a limit
figures: true
save_rollouts: true
progress: true         # on a terminal: the stage of a single run, the live display of a sweep

hydra:
  run:
    dir: ${lfd_output_dir:}/${lfd_job_id:}     # ${output_root}/${name}, checked first
  sweep:
    dir: ${lfd_output_dir:}
    subdir: ${lfd_job_id:}
  job:
    chdir: false
  callbacks:
    sweep_report:
      _target_: lfdbench.hydra_callbacks.SweepReport
