# @package _global_
# All 30 LASA shapes by the five methods of the seed paper's comparison, two parallel workers.
defaults:
  - override /task: lasa
  - override /hydra/launcher: local_parallel
name: lasa_all
output_root: results
figures: true
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      method: vfp,cvfp,dmp,seds,clfdm
      task.shape: Angle,BendedLine,CShape,DoubleBendedLine,GShape,JShape,JShape_2,Khamesh,LShape,Leaf_1,Leaf_2,Line,Multi_Models_1,Multi_Models_2,Multi_Models_3,Multi_Models_4,NShape,PShape,RShape,Saeghe,Sharpc,Sine,Snake,Spoon,Sshape,Trapezoid,WShape,Worm,Zshape,heee
