"""Lane-marking extraction (onboard BEV and aerial map) and conversion to 2-D point clouds."""
