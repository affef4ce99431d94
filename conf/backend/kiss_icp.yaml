# KISS-ICP: Registration.align_points_to_map on a VoxelHashMap of the ROI, point-to-point with its
# Geman-McClure robust kernel, clouds embedded at z = 0.
# THREADS ARE FIXED PER PROCESS: the first KISS-ICP Registration sets TBB's parallelism for the whole
# process; a later backend asking for a different `threads` is refused (use a new process).
name: kiss_icp
max_iterations: 50
max_correspondence_distance: auto  # metres (as custom.yaml: lane_width / 6, tape 0.05)
translation_tolerance: 1.0e-4      # metres; checked on every library step
rotation_tolerance: 1.0e-4         # radians
nearest: lookup    # index of the shared scoring (same as custom): lookup | kdtree
cell: null         # lookup raster cell in metres; null = the map's resolution
voxel_size: null   # metres; null = max_correspondence_distance (its search only reaches the 27 neighbouring voxels)
max_points_per_voxel: 20   # voxels keep this many (randomly chosen) map points (KISS-ICP default)
kernel: null       # Geman-McClure scale; null = max_correspondence_distance / 9 (KISS-ICP's sigma / 3 convention)
threads: 1         # TBB threads, fixed for the whole process at first use
