"""The planning viewer: a viser browser scene over the same core functions as the command line.

- ``placement``: images on their detector planes, clicks to pixels, screen projection (pure).
- ``picking``: the picks on the target images, their snaps, curves and triangulation (pure).
- ``scene``: drawing the world (mm) in viser: C-arm poses, images, overlays, calibration volume, arm.
- ``app``: the workflow panel in theatre order (calibration, targeting, plan), rehearsal, live arm.
"""
