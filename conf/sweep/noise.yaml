# @package _global_
# Camera sensor noise (scale of read + shot noise; default 1.0) vs success, on a shortened run:
# the first 150 frames of the oval, generated as a 150-frame recording per value.
#   python -m lanebench +sweep=noise hydra/launcher=joblib hydra.launcher.n_jobs=2
# Feeds experiments/conditions.py (results/conditions.md). A command-line value of the swept key replaces the axis.
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      dataset.world.noise_strength: 0.0,1.0,2.0,4.0
dataset:
  world:
    n_frames: 150
logging:
  rerun: false
  progress: false
