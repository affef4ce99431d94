# @package _global_
# CI-sized sweep (well under 2 minutes on 2 cores): python -m lanebench +sweep=smoke
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      dataset.world.track: oval,kidney
      localizer.n_initial: 1,9
dataset:
  world:
    n_frames: 30
    ground_resolution: 0.005  # coarser true floor: faster generation
logging:
  progress: false
