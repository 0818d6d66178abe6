"""lfdbench's Hydra launchers (Hydra looks for launchers in the ``hydra_plugins`` namespace).

``slurm_launcher.SlurmLauncher`` is hydra-submitit-launcher's SLURM launcher with two changes
a benchmark sweep needs: it submits only the jobs without a reusable record, and a job that
ends without a result does not stop the sweep. ``conf/hydra/launcher/slurm.yaml`` selects it.
"""
