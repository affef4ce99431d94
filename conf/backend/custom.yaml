# lanebench's own batched 2-D point-to-point ICP.
name: custom
max_iterations: 50
max_correspondence_distance: 0.10  # metres
translation_tolerance: 1.0e-4
rotation_tolerance: 1.0e-4
nearest: lookup   # lookup (precomputed raster table, O(1)) | kdtree (exact, scipy)
cell: null        # lookup raster cell in metres; null = the map's resolution
