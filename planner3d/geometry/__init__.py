"""Multiple-view geometry of the C-arm (thesis Chapter 3, Appendix A): the pure core.

Modules, one concern each: ``checks`` (input validation), ``camera`` (P, DLT, decomposition,
projection), ``carm`` (C-arm poses and their cameras), ``distortion`` (image-intensifier
distortion models), ``local_distortion`` (the local residual spline on top of them),
``calibration`` (one view), ``epipolar`` (F, epipoles, lines, curves), ``triangulation`` (DLT,
optimal, covariance), ``stereo`` (a calibrated view pair working on raw pixels), ``quality``
(the thesis's report), ``transforms`` (rigid transforms and rotations, ``T_a_b``), ``markers``
(marker sets), ``optimise`` (checked optimiser results).
"""
