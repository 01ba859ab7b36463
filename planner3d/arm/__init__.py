"""The needle-positioning arm: description file, kinematics, URDF, workspace, error propagation."""
