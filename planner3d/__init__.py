"""planner3d: a planner for fluoroscopy-guided needle placement.

A stereo pair of C-arm images is calibrated against a calibration object, the surgeon picks the
entry and target points with epipolar help, the points are triangulated, a passive 5-joint arm is
registered from four markers on its wrist, and the five joint angles to set by hand are computed.

Layers: ``geometry``, ``arm``, ``simulate``, ``detection``, ``targeting`` are the pure core (numpy,
scipy, OpenCV); ``io`` reads and writes files; ``cli``, ``viewer``, ``readout`` are thin edges.
"""

__version__ = "0.1.0"
