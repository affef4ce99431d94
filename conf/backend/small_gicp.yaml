# small_gicp.align with a KdTree of the ROI built once per target, clouds embedded at z = 0.
name: small_gicp
max_iterations: 50
max_correspondence_distance: auto  # metres (as custom.yaml: lane_width / 6, tape 0.05)
translation_tolerance: 1.0e-4      # metres (small_gicp translation_epsilon)
rotation_tolerance: 1.0e-4         # radians (small_gicp rotation_epsilon)
nearest: lookup    # index of the shared scoring (same as custom): lookup | kdtree
cell: null         # lookup raster cell in metres; null = the map's resolution
registration_type: ICP  # ICP | GICP. Point-to-plane (PLANE_ICP) is refused: on z = 0 all normals are vertical
threads: 1         # num_threads of every small_gicp call
num_neighbors: 20  # GICP covariance neighbourhood
