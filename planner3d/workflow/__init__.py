"""The planner's steps on a recorded case, as the command line and the viewer both run them.

``calibrate`` (case -> both views calibrated, with the thesis's report) and ``plan`` (case +
calibration + picks -> the five joint angles), ``verify`` (the verify pair -> the miss),
``plots`` (the calibration drawn as a PNG). No GUI, no printing.
"""
