# @package _global_
# The seed paper's Figure 4: GridDTWD on Angle, GShape and JShape by the paper's five methods.
defaults:
  - override /task: lasa
  - override /hydra/launcher: local_parallel
name: paper_fig_dtwd
output_root: results
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      method: vfp,cvfp,dmp,seds,clfdm
      task.shape: Angle,GShape,JShape
