"""A simulated C-arm theatre: cone-beam X-ray images with known ground truth, written as recorded cases.

Layers, one module each:

The C-arm's pose geometry (true pinhole P = K R [I | -C] of a pose) is ``planner3d.geometry.carm``,
shared with the planner.

- ``intensifier``: the true image-intensifier distortion field and the video chain (vignetting,
  blur, quantum noise, 8-bit display, circular field, burned-in text).
- ``field_distortion``: the intensifier's smooth local distortion (a few tenths of a pixel,
  partly following the magnetic field).
- ``raycast``: exact line integrals (chord lengths) of rays through convex solids and shells.
- ``conics``: analytic images of spheres and circles (test oracles, blob-centre truth).
- ``scene``: what is in the beam: calibration object, phantoms, the arm at its joint angles.
- ``render``: one image from bodies, camera and intensifier.
- ``theatre``: a session (poses, re-positioning, read-out, clicks) -> a recorded case with truth.
- ``library``: scenes by name, ``simulate_case``, and the bundled library of the thesis's test
  campaign (``assets/cases``, ``build_library``).
"""
