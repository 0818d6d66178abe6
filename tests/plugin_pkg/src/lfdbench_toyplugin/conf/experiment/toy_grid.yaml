# @package _global_
# A third-party experiment overlay: the toy method beside two built-ins on the toy task.
name: toy_grid
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      method: toy_linear,vfp,dmp
