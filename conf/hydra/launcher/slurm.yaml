# SLURM through hydra-submitit-launcher: each job of the sweep is one task of a SLURM job
# array, and the sweep command (on the login node) waits for them, then writes the report.
#
#   lfdbench -m method=vfp,dmp task.shape=Angle,GShape hydra/launcher=slurm \
#     hydra.launcher.partition=YOUR_PARTITION hydra.launcher.account=YOUR_ACCOUNT
#
# What to set on a real cluster (every key below can be overridden the same way):
# - partition (and account, qos if your site needs them): no default that fits every site;
# - timeout_min: SLURM's time limit per job. It must exceed timeout_s (lfdbench's own limit,
#   default 1800 s = 30 min) plus start-up; submitit asks SLURM for a signal signal_delay_s
#   (120 s) before it, and a job still running then is recorded as `timeout`;
# - cpus_per_task / mem_gb: a LASA job is single-threaded and needs well under 1 GB; iiwa
#   about 1 GB; CVF-P's SOS programs want 2 cores;
# - array_parallelism: how many of the sweep's jobs run at once (your fair share);
# - a shared filesystem: the sweep folder (output_root/name, default ./outputs/default) and
#   submitit_folder must be on storage that the login node and the compute nodes both see,
#   and the compute nodes need the same Python environment (sbatch passes on the submitting
#   shell's environment, PATH and PYTHONPATH included, by default);
# - logs: each SLURM job's stdout/stderr goes to submitit_folder
#   (<sweep folder>/.submitit/<array job id>/<id>_<task>_log.out|.err); run records go to
#   the job folders as with every launcher.
# sacct without slurmdbd: lfdbench then reads job states from scontrol (lfdbench/slurm.py).
defaults:
  - submitit_slurm
# hydra-submitit-launcher's launcher, submitting only the jobs without a reusable record and
# going on past a job that ends without a result (hydra_plugins/lfdbench_launcher)
_target_: hydra_plugins.lfdbench_launcher.slurm_launcher.SlurmLauncher
partition: null
account: null
timeout_min: 60
cpus_per_task: 2
mem_gb: 8
nodes: 1
tasks_per_node: 1
array_parallelism: 64
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
