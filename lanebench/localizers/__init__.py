"""Localization methods behind one protocol (`Localizer`), looked up by the config's `localizer.name`.

paper: the faithful method of the paper (ROI, K starts, ICP, lowest NN RMSE, propagation).
robust: lanebench's tracker (motion prior, class-aware likelihood field, mount estimation, fusion, health).
pf: a particle filter on the same likelihood field (global start, KLD sampling, random injection).
"""

from __future__ import annotations

from lanebench.localizers.base import Estimate, FrameInput, Localizer, ViewData
from lanebench.localizers.paper import FrameEstimate, LocalizerSettings, PaperLocalizer, initial_offsets
from lanebench.localizers.pf import ParticleFilter, PFSettings
from lanebench.localizers.robust import RobustLocalizer, RobustSettings

LOCALIZERS = ("paper", "robust", "pf")
# read by the run, not by a method
SHARED_KEYS = (
    "name",
    "init",
    "initial_pose",
    "init_perturbation",
    "polyfit",
    "clean_map",
    "floor_smoothing_px",
    "glare_from_contrast",
)

__all__ = [
    "LOCALIZERS",
    "SHARED_KEYS",
    "Estimate",
    "FrameEstimate",
    "FrameInput",
    "Localizer",
    "LocalizerSettings",
    "PFSettings",
    "PaperLocalizer",
    "ParticleFilter",
    "RobustLocalizer",
    "RobustSettings",
    "ViewData",
    "initial_offsets",
]
