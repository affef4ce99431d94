# The built-in synthetic world: generated on first use, cached by its config (LANEBENCH_CACHE).
# Every field of lanebench.world.generate.SyntheticConfig can be overridden: dataset.world.track=kidney
# A null (~) key takes the preset's value (lanebench/world/presets.py): preset=tape | duckietown | road
kind: synthetic
cache_dir: ${oc.env:LANEBENCH_CACHE,'~/.cache/lanebench'}  # generated recordings live here, map features under maps/
max_frames: null  # process only the first N frames (null = all)
strict: false     # false: an unreadable frame is flagged "unreadable" and the run goes on | true: it stops the run
frame_cache: auto  # decoded frames kept under <cache_dir>/frames for the next job: auto (in a sweep) | true | false
frame_cache_mb: 4096  # all frame caches together (a 640x480 frame is 0.9 MB); the oldest are removed first
world:
  name: ''
  seed: ${seed}  # from the top-level seed
  preset: tape  # tape (1:10 tape track) | duckietown (tiles, yellow centre line) | road (3.5 m lanes, 10 cm/px map)
  track: null  # oval | kidney | rectangle | trefoil | teardrop | tiles4x3 | tiles6x3 (null: the preset's)
  lane_width: null  # metres between adjacent marking centres
  line_width: null
  dash_length: null
  gap_length: null
  track_scale: null  # the layout enlarged this many times
  centre_width: null  # centre dash width (null in the preset: line_width)
  centre_colour: null  # white | yellow
  dash_drop: 0.0  # fraction of centre-line dashes missing (worn paint)
  ground_resolution: null
  room_margin: null
  n_boxes: null
  wall_strip: null
  pipe: null
  cable: null
  floor_bgr: null
  joint_spacing: null  # floor joints / tile seams (0: none)
  floor_grain: null  # std (grey levels) of the floor's fine grain
  map_resolution: null  # metres per aerial-map pixel
  map_margin: null
  n_glare: 7
  glare_strength: 0.5  # 1.0 saturates reflections into holes in the tape (hard)
  illumination_gradient: 0.25
  mosaic_patches: 0.04
  map_blur: 0.6
  map_jpeg_quality: 82
  image_width: 640
  image_height: 480
  fx: null
  fy: null
  cx: 320.0
  cy: 240.0
  distortion: [0.0, 0.0, 0.0, 0.0, 0.0]
  mount_x: null
  mount_y: 0.0
  mount_z: null
  mount_pitch_deg: null
  mount_yaw_deg: 0.0
  mount_roll_deg: 0.0
  wobble_deg: 0.7
  exposure_strength: 1.0
  noise_strength: 1.0
  read_noise: 2.0
  shot_noise: 0.35
  blur_sigma: 0.7
  vignetting: 0.25
  frame_format: jpg  # jpg | png (lossless, about 6x larger)
  frame_jpeg_quality: 95
  renderer: fast  # fast (homography warps) | exact (a ray per pixel; same picture within a grey level, ~10x slower)
  speed: null
  fps: 30.0
  n_frames: null  # null = `laps` laps
  laps: 1.0
  start_s: 0.0
  speed_variation: 0.0
  wander: null
  wander_wavelength: null
  odom_scale_error: 0.02
  odom_yaw_bias: 0.004
  odom_trans_noise: 0.01
  odom_yaw_noise: 0.002
