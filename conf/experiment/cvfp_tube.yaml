# @package _global_
# CVF-P with contraction certified on a tube of radius 2 mm around every fitted path
# (method.tube_radius, issue #17), degree 5 and tau 0.1, on all 30 LASA shapes. A measured
# negative result: as stable and as accurate as degree 3, tau 0.1, at 40-76x its fit time
# (README, "CVF-P on a certified tube").
defaults:
  - override /method: cvfp
  - override /task: lasa
  - override /hydra/launcher: local_parallel
name: cvfp_tube
output_root: results
figures: false
method:
  degree: 5
  tau: 0.1
  tube_radius: 2.0
hydra:
  mode: MULTIRUN
  launcher:
    n_jobs: 1   # two 20x20-block SOS programs at once thrash 2 cores
  sweeper:
    params:
      task.shape: Angle,BendedLine,CShape,DoubleBendedLine,GShape,JShape,JShape_2,Khamesh,LShape,Leaf_1,Leaf_2,Line,Multi_Models_1,Multi_Models_2,Multi_Models_3,Multi_Models_4,NShape,PShape,RShape,Saeghe,Sharpc,Sine,Snake,Spoon,Sshape,Trapezoid,WShape,Worm,Zshape,heee
