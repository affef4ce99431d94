# The paper's localizer: heading-oriented ROI around the prediction, K initial poses,
# ICP from each, lowest NN RMSE kept, next prediction = this result (no motion model).
name: paper
roi_length: auto              # metres along the predicted heading (must exceed the view: see README); tape: 4.0
roi_width: ${.roi_length}     # metres across (square by default)
roi_forward_offset: 0.0
n_initial: 9
spread_xy: auto               # metres between neighbouring initial poses (< half a dash period); tape: 0.05
spread_yaw_deg: 5.0
pattern: lattice              # lattice (deterministic) | random (seeded by `seed`)
min_source_points: 30
min_roi_points: 50
max_nn_rmse: auto             # metres; a worse best fit keeps the prediction (flagged); tape: 0.25
motion: none                  # none (paper) | odometry (compose odometry increments)
skip_unknown: true            # onboard points landing in suppressed glare (no map evidence) are skipped
init: recording               # recording (dataset.yaml initial_pose) | groundtruth
initial_pose: null            # explicit [x, y, yaw] overrides both
init_perturbation: [0.0, 0.0, 0.0]  # [forward m, left m, yaw deg] added to the first pose
