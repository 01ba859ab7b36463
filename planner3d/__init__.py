"""planner3d: a planner for fluoroscopy-guided needle placement.

A stereo pair of C-arm images is calibrated against a calibration object, the surgeon picks the
entry and target points with epipolar help, the points are triangulated, a passive 5-joint arm is
registered from four markers on its wrist, and the five joint angles to set by hand are computed.

Layers, lowest first; a package imports only packages below it (``tests/test_layering.py`` checks
this from the imports, function-level ones included, and that no cycle exists):

1. ``errors``, then ``paths`` and ``safe_files``: the exception family; where bundled files are
   (and bundled case names); reading only regular files, with size caps and bounded JSON.
2. the pure core (numpy, scipy, OpenCV; no GUI): ``geometry`` (multiple-view geometry,
   ``transforms``, marker sets) < ``arm`` (description, kinematics, the joint read-out grid) <
   ``detection`` and ``targeting`` (side by side: neither imports the other).
3. ``io``: the planner's files (marker files, recorded cases, images); it may import the core.
4. ``simulate`` (the simulated theatre: physics, written out as recorded cases) and ``rehearsal``
   (a trainee's score and history), side by side.
5. ``workflow``: the planner's steps (calibrate, plan, verify) over the core and io; the command
   line and the viewer both run them.
6. thin edges, in this order: ``readout`` (the arm's serial line) < ``viewer`` < ``bench``
   (benchmarks, and the simulated surgeon who drives the workflow) < ``cli``.
"""

__version__ = "0.1.0"
