# Bird's-eye view output area in vehicle metres (like MATLAB's birdsEyeView).
x_min: 0.15       # nearest ground ahead
x_max: 1.5        # farthest ground ahead
y_min: -0.75      # right
y_max: 0.75       # left
resolution: 0.005 # metres per BEV pixel
