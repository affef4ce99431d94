# A recording folder in the shared format (dataset.yaml, map.yaml, camera.yaml, frames/ ...).
kind: folder
path: null        # required: dataset.path=/some/recording
cache_dir: ${oc.env:LANEBENCH_CACHE,'~/.cache/lanebench'}  # map features are cached under <cache_dir>/maps ('' = off)
max_frames: null  # process only the first N frames (null = all)
strict: false     # false: an unreadable frame is flagged "unreadable" and the run goes on | true: it stops the run
frame_cache: auto  # decoded frames kept under <cache_dir>/frames for the next job: auto (in a sweep) | true | false
frame_cache_mb: 4096  # all frame caches together (a 640x480 frame is 0.9 MB); the oldest are removed first
