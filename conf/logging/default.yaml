rerun: true        # write run.rrd (open with: rerun run.rrd)
map_image: true    # include the aerial image as a background in the map view
jpeg_quality: 80
progress: true     # progress bar over frames with live RMSE
