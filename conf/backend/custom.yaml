# lanebench's own batched 2-D point-to-point ICP (all K initial poses in one batch).
name: custom
max_iterations: 50
max_correspondence_distance: auto  # metres; auto = lane_width / 6 (tape: 0.05, a third of the 0.15 m line spacing)
translation_tolerance: 1.0e-4      # metres; a start has converged when its step moves less ...
rotation_tolerance: 1.0e-4         # ... than this (radians) too
nearest: lookup    # lookup (precomputed raster table, O(1), rebuilt only when the ROI changes) | kdtree (exact, scipy)
cell: null         # lookup raster cell in metres; null = the map's resolution
robust: none       # none | huber | cauchy: pair weights with scale robust_scale (libpointmatcher-style)
robust_scale: auto # metres (tape: 0.02)
trim_ratio: 1.0    # < 1 keeps only this fraction of each start's closest pairs (TrimmedDist)
