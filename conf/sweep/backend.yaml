# @package _global_
# Every ICP backend on the same recording: python -m lanebench +sweep=backend
# (accuracy and fps per backend in one table; add dataset.max_frames=N for a quicker look)
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      backend: custom,open3d,kiss_icp,small_gicp
