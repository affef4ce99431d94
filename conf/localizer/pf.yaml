# lanebench's particle filter (Monte Carlo localization after AMCL / YabLoc) on the robust tracker's
# class-aware likelihood field. Starts globally without a first pose (localizer.init=global, or a
# recording without initial_pose and ground truth). Distance scales come from the map and lane width.
name: pf
clean_map: true               # the map keeps only line-shaped blobs (as the robust tracker's)
polyfit: false                # keep every line-shaped marking blob (as the robust tracker's)
floor_smoothing_px: 1         # onboard floor level from the raw brightness (the robust tracker's 3 made the global start pick the kidney bend's 180 deg twin: see README)
glare_from_contrast: false    # aerial: as the robust tracker's (off: see the README)
motion: auto                  # auto (odometry if the recording has it, else constant_velocity) | odometry | constant_velocity
odometry_noise:               # std per step (AMCL-style), drawn per particle
  trans_per_m: 0.05
  rot_per_rad: 0.05
  rot_per_m: 0.02
  trans_per_s: 0.01
  rot_per_s: 0.01
  start_speed: 1.0
  yaw_bias: 0.01              # rad/s: prior std of the odometry's yaw-rate bias, learnt from the estimates (the robust tracker's)
  scale: 0.05                 # prior std of the odometry's distance scale error, learnt
velocity_noise:               # the same for constant velocity (the robust tracker's values, but a tighter turn-rate walk: see pf.py)
  trans_per_m: 0.1
  rot_per_rad: 0.1
  rot_per_m: 0.05
  trans_per_s: 0.1
  rot_per_s: 0.5
  start_speed: 1.0            # m/s std of the unknown speed before a mode is claimed
init_sigma_xy: 0.03           # metres: particles' spread around a given first pose
init_sigma_yaw_deg: 3.0
min_particles: 100            # KLD sampling floor (AMCL min_particles)
max_particles: 5000           # KLD sampling cap (AMCL max_particles); a global start holds more
kld_error: 0.05               # AMCL kld_err
kld_quantile: 0.99            # probability of the KLD bound (AMCL kld_z as a probability)
resample_ess: 0.5             # low-variance resampling when ESS < this share of the particles
z_rand: 0.05                  # uniform outlier share of a point's likelihood (AMCL laser_z_rand)
injection: true               # random particles when the fit collapses (w_fast / w_slow), AMCL's recovery
alpha_slow: 0.001             # AMCL recovery_alpha_slow
alpha_fast: 0.1               # AMCL recovery_alpha_fast
mode_share: 0.9               # a pose is claimed (not `searching`) once one mode holds this weight share
refine: true                  # report the field registration from the mode (PF + local refinement) | false: mode mean
mount: estimated              # estimated (pitch / roll per frame from the refinement) | fixed (camera.yaml)
mount_sigma_deg: 2.0          # first guess of the std of the pitch / roll about camera.yaml (then measured)
mount_rate_deg_s: 10.0        # first guess of how fast pitch / roll change (then measured)
class_aware: true             # solid matches solid, dashed matches dashed
paint_band: false             # true: a point within a quarter marking width of its centreline (where a point, the mean of a cell half a marking wide, sits on the paint) is no misfit; the width-as-noise model rewards a state that narrows the paint band (README: the measurement floor)
skip_unknown: true            # skip points the mode places in map regions without information
min_source_points: 30
min_fit_fraction: 0.5         # a frame with fewer points near their marking is lost
init: recording               # recording (dataset.yaml initial_pose) | groundtruth | global (no first pose)
initial_pose: null            # explicit [x, y, yaw] overrides both
init_perturbation: [0.0, 0.0, 0.0]  # [forward m, left m, yaw deg] added to the first pose
