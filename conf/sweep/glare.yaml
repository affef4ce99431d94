# @package _global_
# Specular glare in the aerial map (default 0.5; 1.0 saturates reflections into holes in the tape)
# vs success, on a shortened run:
# the first 150 frames of the oval, generated as a 150-frame recording per value.
#   python -m lanebench +sweep=glare hydra/launcher=joblib hydra.launcher.n_jobs=2
# Feeds experiments/conditions.py (results/conditions.md). A command-line value of the swept key replaces the axis.
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      dataset.world.glare_strength: 0.0,0.5,0.75,1.0
dataset:
  world:
    n_frames: 150
logging:
  rerun: false
  progress: false
