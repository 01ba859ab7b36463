"""The planning viewer: a viser browser scene over the same core functions as the command line.

- ``placement``: images on their detector planes, clicks to pixels, screen projection (pure).
- ``picking``: the picks on the target images, their snaps, curves and triangulation (pure).
- ``live_arm``: following the arm's read-out, the per-joint table (target, current, difference).
- ``uploads``: new cases written from the viewer (uploaded calibration images, saved picks).
- ``scene``: drawing the world (mm) in viser: C-arm poses, images, overlays, points, the arm.
- ``app``: ``PlannerViewer``, the workflow panel in theatre order (calibration, targeting, plan),
  rehearsal, live arm; ``planner3d view`` runs it.
"""
