# @package _global_
# Number of initial poses per frame: python -m lanebench +sweep=inits
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      localizer.n_initial: 1,5,9,27
