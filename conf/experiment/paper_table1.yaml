# @package _global_
# The seed paper's Table 1: LASA Angle, the paper's five methods, paper settings (add yours
# with e.g. `method=vfp,cvfp,dmp,seds,clfdm,mine`).
# Run sequentially so TrainingTime and IntegrationSpeed are not inflated by a
# second job sharing the 2 cores.
defaults:
  - override /task: lasa
name: paper_table1
output_root: results
task:
  shape: Angle
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      method: vfp,cvfp,dmp,seds,clfdm
