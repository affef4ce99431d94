# Lane-feature extraction as in the paper (onboard BEV and aerial map).
lane_width: null   # metres between adjacent marking centres, if dataset.yaml has none
scale_frames: 10   # frames used by onboard.scale=auto
mount: null        # null: each localizer's default (paper: camera.yaml fixed; robust: estimated) | fixed | estimated (per-frame pitch / roll)
onboard:
  scale: 1.0       # vehicle-frame scale factor for lane-width consistency, or 'auto'
  voxel: 0.0       # voxel downsampling (metres); 0 keeps every marking pixel
  roi_erode_px: 3
  segmentation:
    max_line_width: 0.06
    contrast_threshold: 0.25
    max_saturation: 0.35
    min_cluster_area: 0.0005
  polyfit:
    enabled: true
    n_windows: 8
    window_half_width: 0.06
    min_separation: 0.12
    min_pixels: 40
    band: 0.04
    max_lines: 4
aerial:
  voxel: 0.0
  glare_level: 240.0  # local background this bright (0..255) = saturated reflection
  glare_min_area: 0.002
  glare_dilate: 0.02
  unknown_margin: 0.05  # glare grown by this is "unknown": onboard points there are skipped
  segmentation:
    max_line_width: 0.06
    contrast_threshold: 0.25
    max_saturation: 0.35
    min_cluster_area: 0.0005
