"""The planner's steps on a recorded case, as the command line and the viewer both run them.

``calibrate`` (case -> both views calibrated, with the thesis's report) and ``plan`` (case +
calibration + picks -> the five joint angles). Pure core: no GUI, no printing.
"""
