# A recording folder in the shared format (dataset.yaml, map.yaml, camera.yaml, frames/ ...).
kind: folder
path: null        # required: dataset.path=/some/recording
cache_dir: ${oc.env:LANEBENCH_CACHE,'~/.cache/lanebench'}  # map features are cached under <cache_dir>/maps ('' = off)
max_frames: null  # process only the first N frames (null = all)
strict: false     # false: an unreadable frame is flagged "unreadable" and the run goes on | true: it stops the run
