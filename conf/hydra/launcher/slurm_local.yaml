# The single-node test cluster of scripts/slurm_local.sh (partition debug, this machine's
# cores): the SLURM launcher with small jobs, used by tests/test_slurm.py and
# benchmarks/bench_slurm.py. On a real cluster use hydra/launcher=slurm.
defaults:
  - slurm
partition: debug
timeout_min: 10        # SLURM's limit per job (lfdbench's timeout_s stays the tighter one)
cpus_per_task: 1
mem_gb: 1
array_parallelism: 2   # the machine's 2 cores
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
