# @package _global_
# Worn paint (fraction of centre-line dashes missing, in the world and so in both views; default 0.0)
# vs success, on a shortened run:
# the first 150 frames of the oval, generated as a 150-frame recording per value.
#   python -m lanebench +sweep=worn_paint hydra/launcher=joblib hydra.launcher.n_jobs=2
# Feeds experiments/conditions.py (results/conditions.md). A command-line value of the swept key replaces the axis.
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      dataset.world.dash_drop: 0.0,0.25,0.5,0.75
dataset:
  world:
    n_frames: 150
logging:
  rerun: false
  progress: false
