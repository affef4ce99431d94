# @package _global_
# ROI size sweep (square ROI side in metres): python -m lanebench +sweep=roi
# Add backend=... or dataset.world.track=... overrides; a command-line value of a swept key replaces that axis.
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      localizer.roi_length: 1.5,2.0,3.0,4.0,6.0
