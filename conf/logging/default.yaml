rerun: true        # write run.rrd (open with: rerun run.rrd)
map_image: true    # include the aerial image as a background in the map view
jpeg_quality: 80
image_every: 1     # log the camera image, BEV and lane mask every N frames (poses, clouds, metrics: every frame)
progress: true     # progress bar over frames with live RMSE
