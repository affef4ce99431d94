# lanebench's robust tracker: motion prior with covariance, solid/dashed-aware likelihood field on the
# whole map, per-frame camera pitch/roll, MAP selection over dash-period candidates, information-form
# fusion, health monitor (ok | degenerate | lost). Distance thresholds come from the map and lane width;
# auto = from the recording's scale (lanebench/scale.py): the tape value x lane_width / 0.30 m (per metre: divided).
name: robust
clean_map: true               # the map keeps only line-shaped blobs (width near the marking width, elongated)
polyfit: false                # keep every line-shaped marking blob: the paper's polynomial band (extractor.onboard.polyfit) drops dashes on tight bends
floor_smoothing_px: 3         # onboard: the floor level is opened from the brightness box-averaged over 3x3 px, not from raw noise (the paper: 1)
glare_from_contrast: false    # aerial: true takes a floor too bright for any paint to pass the contrast test, 255 / (1 + contrast_threshold), as glare (unknown): off: a wash over the tables, see the README's Any road scale
motion: auto                  # auto (odometry if the recording has it, else constant_velocity) | odometry | constant_velocity | none
odometry_noise:               # std per step (AMCL-style): grows with distance and turn driven
  trans_per_m: 0.05           # metres per metre driven
  rot_per_rad: 0.05           # radians per radian turned
  rot_per_m: auto             # radians per metre driven (tape: 0.02)
  trans_per_s: auto           # metres per second, whatever the step (tape: 0.01)
  rot_per_s: 0.01             # radians per second
  start_speed: 1.0            # m/s (unused by odometry)
  yaw_bias: 0.01              # rad/s (0.6 deg/s): prior std of the odometry's yaw-rate bias (a MEMS gyro's order), learnt from the fixes; 0: not estimated
  scale: 0.05                 # prior std of the odometry's distance scale error (tyre wear, wheel slip), learnt; 0: not estimated
velocity_noise:               # the same for constant velocity (repeats the last estimated motion)
  trans_per_m: 0.1
  rot_per_rad: 0.1
  rot_per_m: auto             # tape: 0.05
  trans_per_s: auto           # m/s per square-root second: the speed's random walk, the filtered twist's process noise (tape: 0.1)
  rot_per_s: 2.0              # rad/s per square-root second: the turn rate's random walk, loose enough to follow a bend's onset (the markings leave the slide along a single arc to this prior)
  start_speed: auto           # m/s std of the speed before any estimate (tape: 1.0)
init_sigma_xy: auto           # metres: how far the first pose may be off (tape: 0.03)
init_sigma_yaw_deg: 3.0
mount: estimated              # estimated (pitch and roll per frame, jointly with the pose) | fixed (camera.yaml)
mount_sigma_deg: 2.0          # first guess of the std of the camera's pitch / roll about camera.yaml (then measured)
mount_rate_deg_s: 10.0        # first guess of how fast pitch / roll change (then measured)
class_aware: true             # solid matches solid, dashed matches dashed (false: all markings alike)
dash_candidates: true         # also start one dash period ahead and behind the prediction
selection: posterior          # posterior (field likelihood x motion prior) | likelihood (best fit alone)
fusion: true                  # the motion prior enters the registration (false: registration alone)
remap: true                   # a direction the markings leave free (a slide along one arc) moves by the prior alone (Zhang et al.)
skip_unknown: true            # skip points that the prediction places in map regions without information
paint_band: false             # true: a point within a quarter marking width of its centreline (where a point, the mean of a cell half a marking wide, sits on the paint) is no misfit; the width-as-noise model rewards a state that narrows the paint band (README: the measurement floor)
min_source_points: 30
min_fit_fraction: 0.5         # a frame with fewer points near their marking is lost
recovery: true                # after 2 lost frames within a view length: search around the dead-reckoned pose and the whole map
max_hypotheses: 64            # at most this many hypotheses alive while searching (a compute budget)
init: recording               # recording (dataset.yaml initial_pose) | groundtruth | global (no pose: search the whole map)
initial_pose: null            # explicit [x, y, yaw] overrides both
init_perturbation: [0.0, 0.0, 0.0]  # [forward m, left m, yaw deg] added to the first pose
