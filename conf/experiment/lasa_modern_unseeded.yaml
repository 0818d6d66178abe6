# @package _global_
# Issue #16, second grid of lasa_modern (same folder): the methods whose fit depends on no seed
# (VF-P and CVF-P are convex programs, DMP a regression), at the default seed 0 only.
# See lasa_modern.yaml for why the experiment is two grids.
defaults:
  - override /task: lasa
  - override /hydra/launcher: local_parallel
name: lasa_modern
output_root: results
figures: true
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      method: vfp,cvfp,dmp
      task.shape: Angle,BendedLine,CShape,DoubleBendedLine,GShape,JShape,JShape_2,Khamesh,LShape,Leaf_1,Leaf_2,Line,Multi_Models_1,Multi_Models_2,Multi_Models_3,Multi_Models_4,NShape,PShape,RShape,Saeghe,Sharpc,Sine,Snake,Spoon,Sshape,Trapezoid,WShape,Worm,Zshape,heee
