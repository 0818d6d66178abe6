# @package _global_
# The seed paper's Figure 6 with CVF-P: the five pick-and-place conditions, 8 seeded runs each.
# Paper settings: degree 2, tau = 0.1, M = I, SCS for 2500 iterations. Two additions, recorded in
# every run record: the program asks for rate 1.01 tau (tau_margin) so that SCS's
# iteration-limited solution still certifies tau itself, and a ridge of 1e-6 picks small
# coefficients in the directions one path per demonstration leaves free (without it the field
# strays from noisy starts). Three demonstrations per phase (the nominal one and two seeded
# variations; the paper's teleoperator "demonstrates a few trajectories").
# The VF-P half of the figure is experiment iiwa_fig6_vfp, which writes into the same folder.
defaults:
  - override /method: cvfp
  - override /task: iiwa
name: iiwa_fig6
output_root: results
method:
  degree: 2
  tau: 0.1
  solver: SCS
  solver_options:
    max_iters: 2500
  tau_margin: 0.01
  ridge: 1.0e-6
task:
  n_demos: 3
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      task.condition: home,noise_0.05,noise_0.1,obstacle_static,obstacle_moving
