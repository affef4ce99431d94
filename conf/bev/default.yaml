# Bird's-eye view output area in vehicle metres (like MATLAB's birdsEyeView).
# auto = from the recording's scale (lanebench/scale.py): the tape value x lane_width / 0.30 m; a number wins.
x_min: auto       # nearest ground ahead (tape: 0.15)
x_max: auto       # farthest ground ahead (tape: 1.5, five lanes)
y_min: auto       # right (tape: -0.75)
y_max: auto       # left (tape: 0.75)
resolution: auto  # metres per BEV pixel (tape: 0.005; never coarser than the map's pixel)
