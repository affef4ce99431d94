# A recording folder in the shared format (dataset.yaml, map.yaml, camera.yaml, frames/ ...).
kind: folder
path: null        # required: dataset.path=/some/recording
max_frames: null  # process only the first N frames (null = all)
strict: false     # false: an unreadable frame is flagged "unreadable" and the run goes on | true: it stops the run
