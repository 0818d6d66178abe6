# @package _global_
# The VF-P (no contraction) half of the seed paper's Figure 6: degree 2 and the same data,
# ridge and task settings as iiwa_fig6 (CVF-P), only the contraction constraint is off.
defaults:
  - override /method: vfp
  - override /task: iiwa
name: iiwa_fig6
output_root: results
method:
  degree: 2
  ridge: 1.0e-6
task:
  n_demos: 3
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      task.condition: home,noise_0.05,noise_0.1,obstacle_static,obstacle_moving
