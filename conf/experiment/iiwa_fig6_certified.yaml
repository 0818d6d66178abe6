# @package _global_
# Figure 6's five conditions with a CVF-P setting chosen from what the task asks of it
# (issue #17), beside the paper's own settings (experiment iiwa_fig6, unchanged).
#
# Two requirements, each turned into a bound with the contraction rate tau (M = I):
# - a phase that stops by the speed rule must stop inside the goal tolerance g = 0.02 rad.
#   Contraction towards the goal's equilibrium gives |f(q)| >= tau |q - q*| wherever it holds,
#   so a stop at joint speed s means |q - q*| <= s / tau: tau >= s / g. The paper's s = 0.01
#   needs tau >= 0.5; here s = 0.005 (task.stop_speed), so tau >= 0.25;
# - the largest start perturbation of the noise conditions (0.1 rad per joint, 0.265 rad in
#   norm) must decay below g within the time a phase is allowed (3 x the shortest
#   demonstration, 4.06 s): exp(-tau 12.2 s) 0.265 <= 0.02, tau >= 0.21.
# tau = 0.3 is the weakest round rate above both; a stronger one pulls harder towards the
# demonstrated place path, which the static obstacle blocks (tau 0.5: the arm stops 0.47 rad
# short of the tray in all 8 episodes, measured). Clarabel solves the degree-2 programs to
# its default tolerances (SCS's 2500 iterations do not reach tau 0.3 reliably); tau_margin and
# the ridge are those of iiwa_fig6. Every fit's certificate is checked by the independent
# checker (run.json: certificate).
defaults:
  - override /method: cvfp
  - override /task: iiwa
name: iiwa_fig6_certified
output_root: results
method:
  degree: 2
  tau: 0.3
  solver: CLARABEL
  tau_margin: 0.01
  ridge: 1.0e-6
task:
  n_demos: 3
  stop_speed: 0.005
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      task.condition: home,noise_0.05,noise_0.1,obstacle_static,obstacle_moving
