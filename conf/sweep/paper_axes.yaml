# @package _global_
# The paper's sweep axes: ROI size x number of initial poses x ICP backend, on the first 150 frames of
# the default recording (straight and curve entry of the oval; about 8 CPU-minutes in total):
#   python -m lanebench +sweep=paper_axes hydra/launcher=joblib hydra.launcher.n_jobs=2
# Feeds experiments/basin.py (results/paper_axes.md). A command-line value of a swept key replaces that axis.
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      localizer.roi_length: 2.0,4.0,6.0
      localizer.n_initial: 1,9
      backend: custom,open3d,kiss_icp,small_gicp
dataset:
  max_frames: 150
logging:
  rerun: false
  progress: false
