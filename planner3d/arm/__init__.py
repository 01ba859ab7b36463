"""The needle-positioning arm: description file, kinematics, URDF, workspace, error propagation,
and its joint read-out (``readout_mapping``: counts <-> θ, the LCD grid)."""
