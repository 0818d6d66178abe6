# Hydra's basic sweeper (same parameters, same jobs in the same order) without its second
# composition of every job to check the batch: lfdbench's own check (lfdbench.validate.check_sweep)
# has composed and checked them all before (hydra_plugins/lfdbench_launcher/sweeper.py).
# The default (conf/config.yaml); hydra/sweeper=basic is Hydra's own.
_target_: hydra_plugins.lfdbench_launcher.sweeper.CheckedSweeper
max_batch_size: null
params: null
