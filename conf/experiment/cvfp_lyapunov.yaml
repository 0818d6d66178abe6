# @package _global_
# CVF-P with a fixed quadratic Lyapunov function V = |x / L|^2 decreasing (dV/dt <= -0.01 V) on
# a sublevel set holding the training data's box (method.lyapunov, issue #17: stability off the
# data), degree 5 and tau 0.1, on all 30 LASA shapes (README, "CVF-P with a decreasing V").
defaults:
  - override /method: cvfp
  - override /task: lasa
  - override /hydra/launcher: local_parallel
name: cvfp_lyapunov
output_root: results
figures: false
method:
  degree: 5
  tau: 0.1
  lyapunov: identity
hydra:
  mode: MULTIRUN
  launcher:
    n_jobs: 1
  sweeper:
    params:
      task.shape: Angle,BendedLine,CShape,DoubleBendedLine,GShape,JShape,JShape_2,Khamesh,LShape,Leaf_1,Leaf_2,Line,Multi_Models_1,Multi_Models_2,Multi_Models_3,Multi_Models_4,NShape,PShape,RShape,Saeghe,Sharpc,Sine,Snake,Spoon,Sshape,Trapezoid,WShape,Worm,Zshape,heee
