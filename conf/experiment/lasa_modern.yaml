# @package _global_
# Issue #16: all 30 LASA shapes x the nine methods, the seed-dependent ones over seeds 0, 1, 2.
# Hydra's sweeper takes one cartesian grid and cannot sweep seed for some methods only, and the
# seed is part of a job's identity (a seed-free method run at seeds 1 and 2 would be two more
# jobs with the same numbers). So the experiment is two grids into one folder (as iiwa_fig6 and
# iiwa_fig6_vfp are):
#   lfdbench +experiment=lasa_modern           # this file: the seeded methods x seed 0,1,2 (540 jobs)
#   lfdbench +experiment=lasa_modern_unseeded  # VF-P, CVF-P, DMP at seed 0 (90 jobs)
# The report pools the runs of a method that differ only by seed ("LPV-DS (3 seeds)": mean and
# spread over the seeds as well as over the shapes). A method whose plugin is not installed
# (nnbc, sdsef, sdd need lfdbench[neural]) stops the sweep at the pre-sweep check, before any job.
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
      method: seds,clfdm,lpvds,nnbc,sdsef,sdd
      seed: 0,1,2
      task.shape: Angle,BendedLine,CShape,DoubleBendedLine,GShape,JShape,JShape_2,Khamesh,LShape,Leaf_1,Leaf_2,Line,Multi_Models_1,Multi_Models_2,Multi_Models_3,Multi_Models_4,NShape,PShape,RShape,Saeghe,Sharpc,Sine,Snake,Spoon,Sshape,Trapezoid,WShape,Worm,Zshape,heee
