# Lane-feature extraction as in the paper (onboard BEV and aerial map).
# auto = from the recording's scale (lanebench/scale.py): the tape value x lane_width / 0.30 m; a number wins.
lane_width: null   # metres between adjacent marking centres, if dataset.yaml has none
marking_width: auto  # metres; auto = measured on the map (when a knob needs it)
classes: auto      # marking colours: auto (paper: [white], robust: [white, yellow]) | [white] | [white, yellow]
scale_frames: 10   # frames used by onboard.scale=auto
mount: null        # null: each localizer's default (paper: camera.yaml fixed; robust: estimated) | fixed | estimated (per-frame pitch / roll)
onboard:
  scale: 1.0       # vehicle-frame scale factor for lane-width consistency, or 'auto'
  voxel: 0.0       # voxel downsampling (metres); 0 keeps every marking pixel (at any scale)
  roi_erode_px: 3
  segmentation:
    max_line_width: auto    # tape: 0.06; at least twice the marking width
    contrast_threshold: 0.25
    max_saturation: 0.35
    min_cluster_area: auto  # m² (tape: 0.0005)
  polyfit:
    enabled: true
    n_windows: 8
    window_half_width: auto  # tape: 0.06
    min_separation: auto     # tape: 0.12
    min_pixels: 40
    band: auto               # tape: 0.04
    max_lines: 4
aerial:
  voxel: 0.0
  glare_level: 240.0  # local background this bright (0..255) = saturated reflection
  glare_min_area: auto  # m² (tape: 0.002)
  glare_dilate: auto    # tape: 0.02
  unknown_margin: auto  # glare grown by this is "unknown": onboard points there are skipped (tape: 0.05)
  segmentation:
    max_line_width: auto    # tape: 0.06; at least twice the marking width
    contrast_threshold: 0.25
    max_saturation: 0.35
    min_cluster_area: auto  # m² (tape: 0.0005)
