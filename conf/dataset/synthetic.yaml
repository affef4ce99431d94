# The built-in synthetic world: generated on first use, cached by its config (LANEBENCH_CACHE).
# Every field of lanebench.world.generate.SyntheticConfig can be overridden: dataset.world.track=kidney
kind: synthetic
cache_dir: ${oc.env:LANEBENCH_CACHE,'~/.cache/lanebench'}  # generated recordings live here, map features under maps/
max_frames: null  # process only the first N frames (null = all)
strict: false     # false: an unreadable frame is flagged "unreadable" and the run goes on | true: it stops the run
world:
  name: ''
  seed: ${seed}  # from the top-level seed
  track: oval  # oval | kidney | rectangle | trefoil
  lane_width: 0.3  # metres between adjacent marking centres (1:10 road)
  line_width: 0.025
  dash_length: 0.15
  gap_length: 0.15
  dash_drop: 0.0  # fraction of centre-line dashes missing (worn paint)
  ground_resolution: 0.0025
  room_margin: 1.4
  n_boxes: 4
  wall_strip: true
  pipe: true
  cable: true
  map_resolution: 0.005  # metres per aerial-map pixel
  map_margin: 0.6
  n_glare: 7
  glare_strength: 0.5  # 1.0 saturates reflections into holes in the tape (hard)
  illumination_gradient: 0.25
  mosaic_patches: 0.04
  map_blur: 0.6
  map_jpeg_quality: 82
  image_width: 640
  image_height: 480
  fx: 400.0
  fy: 400.0
  cx: 320.0
  cy: 240.0
  distortion: [0.0, 0.0, 0.0, 0.0, 0.0]
  mount_x: 0.1
  mount_y: 0.0
  mount_z: 0.18
  mount_pitch_deg: 22.0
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
  speed: 0.5
  fps: 30.0
  n_frames: null  # null = `laps` laps
  laps: 1.0
  start_s: 0.0
  speed_variation: 0.0
  wander: 0.025
  wander_wavelength: 4.0
  odom_scale_error: 0.02
  odom_yaw_bias: 0.004
  odom_trans_noise: 0.01
  odom_yaw_noise: 0.002
