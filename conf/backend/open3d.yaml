# Open3D legacy registration_icp, point-to-point, clouds embedded at z = 0; once per initial pose.
# Threads: Open3D uses TBB over all cores and offers no knob (OMP_NUM_THREADS does nothing); pin the
# process's CPU affinity (taskset) to restrict it. It reports no iteration count (logged as -1).
name: open3d
max_iterations: 50
max_correspondence_distance: auto  # metres (as custom.yaml: lane_width / 6, tape 0.05)
translation_tolerance: 1.0e-4      # metres; not an Open3D criterion: judges `converged` via the shared fixed-point check
rotation_tolerance: 1.0e-4         # radians; idem
nearest: lookup    # index of the shared scoring (same as custom): lookup | kdtree
cell: null         # lookup raster cell in metres; null = the map's resolution
relative_fitness: 1.0e-6  # Open3D's own stopping criteria (changes of fitness / inlier RMSE between iterations)
relative_rmse: 1.0e-6
