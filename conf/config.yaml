# lanebench: localize one recording with the paper's lane-ICP method and measure it.
# Groups mirror the pipeline: dataset -> bev -> extractor -> localizer/backend -> logging.
defaults:
  - dataset: synthetic
  - bev: default
  - extractor: paper
  - localizer: paper
  - backend: custom
  - logging: default
  - override hydra/job_logging: stdout  # log lines on the console only: no empty __main__.log per run
  - _self_

seed: 0  # every random choice (initial-pose pattern 'random', the synthetic world) flows from here
resume: true  # skip a run whose output folder already holds a finished metrics.json of the same config

metrics:
  success:
    position_m: 0.10     # a frame succeeds under this position error ...
    heading_deg: 5.0     # ... and this heading error
    flip_tolerance: 0.5  # |lateral error| within (1 +- this) lane widths = solid/dashed flip
    false_confidence_m: 0.10  # a frame reported `ok` but farther off than this is false confidence

hydra:
  run:
    dir: outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}  # pass a fixed hydra.sweep.dir=... to resume a sweep
    subdir: ${lanebench_dirname:${hydra.job.override_dirname}}  # one folder per parameter combination (stable across reruns)
  job:
    chdir: false
    config:
      override_dirname:
        exclude_keys: [sweep, resume, logging.progress, hydra.launcher.n_jobs]
  callbacks:
    aggregate:
      _target_: lanebench.aggregate.AggregateCallback
  help:
    app_name: lanebench
    header: |
      lanebench: camera-only localization on lane markings against an aerial map (ICP),
      measured against ground truth.

        python -m lanebench                                   # built-in synthetic recording
        python -m lanebench dataset=folder dataset.path=DIR   # your own recording
        python -m lanebench +sweep=roi                        # multirun over ROI sizes + table

      Options with a fixed set of values (every other value is a number, a path or true/false):
        dataset=synthetic|folder          dataset.world.track=oval|kidney|rectangle|trefoil|teardrop|tiles4x3|tiles6x3   dataset.strict=false|true
        dataset.world.preset=tape|duckietown|road             extractor.classes=auto|[white]|[white,yellow]
        (a metric knob set to auto derives from the recording's lane width, marking width, map resolution, camera height)
        dataset.world.frame_format=jpg|png                     extractor.onboard.scale=<number>|auto
        localizer=paper|robust|pf         localizer.init=recording|groundtruth|global (robust, pf)
        localizer.motion=none|odometry (paper); auto, odometry, constant_velocity or none (robust)
        localizer.pattern=lattice|random (paper)                localizer.mount=estimated|fixed (robust)
        localizer.selection=posterior|likelihood (robust)
        localizer.initial_pose=null|[x,y,yaw]                  localizer.init_perturbation=[forward_m,left_m,yaw_deg]
        backend=custom|open3d|kiss_icp|small_gicp              backend.nearest=lookup|kdtree
        backend.robust=none|huber|cauchy (custom)              backend.registration_type=ICP|GICP (small_gicp)
        logging.rerun=true|false          logging.progress=true|false       resume=true|false
    footer: |
      Outputs per run: per_frame.csv, metrics.json, trajectory.tum, groundtruth.tum, run.rrd
      (open with: rerun run.rrd). Use --cfg job to print the composed config.
