"""The planning viewer: a viser browser scene over the same core functions as the command line.

- ``session``: ``PlanningSession``, the workflow's state machine (calibrate -> pick -> plan -> set
  the arm -> verify), rehearsal and the live arm's readings; no viser, tested without a browser.
- ``picking``: the picks on the target images, their snaps, curves and triangulation (pure).
- ``viewport``: the 2D picking layout's zoom and pan, cut from the full-resolution images (pure).
- ``placement``: images on their detector planes, clicks to pixels, screen projection (pure).
- ``tab``: one browser tab: its panel, the 2D picking layout, its camera (viser's per-client handles).
- ``world``: the shared 3D layout: C-arm poses, images, rays, points, the plan, the arm.
- ``scene``: drawing helpers in the world (mm).  ``text``: what the panel says.
- ``live_arm``: following the arm's read-out, the per-joint table.  ``uploads``: new cases written.
- ``app``: ``PlannerViewer``, the server wiring the session to the tabs; ``planner3d view`` runs it.
"""
