"""The surgeon sets the arm by its LCD and takes the verify pair (thesis 7.1, 7.4.4), simulated.

Setting the arm: for each joint the surgeon turns it until the LCD shows the reading closest to
the wanted angle. The LCD's readings lie on the read-out grid ``zero + k * step``
(``theatre.read_out``); the true angle then lies anywhere within that count, uniformly (where in
the count the hand stops is the setting error). With quantisation switched off the joint is set
exactly to the wanted angle.

The verify pair: the C-arm moved back to each pose of the targeting (re-positioned again), both
images rendered with the arm as set, and the expert's clicks on the wrist markers, entry and
target. ``workflow.verify`` reads such a pair; ``bench.surgeon`` writes it into a case.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from planner3d.arm.kinematics import forward_kinematics
from planner3d.arm.readout_mapping import nearest_on_grid
from planner3d.errors import PlannerError
from planner3d.geometry.transforms import transform_points
from planner3d.io.case import ViewSelection
from planner3d.simulate.render import render_image
from planner3d.simulate.scene import arm_bodies, bed_bodies
from planner3d.simulate.theatre import (
    FIELD_MARGIN_PX,
    NOMINAL_VIEWS,
    Session,
    Shot,
    Targeting,
    blob_centres_raw,
    reposition,
    stream,
)

Array = npt.NDArray[np.float64]

#: Random-stream keys of the verify round (the simulator uses 1-5 for its own streams).
VERIFY_STREAM = 60
SET_STREAM = 61
VERIFY_IMAGES = {"0deg": "verify_0.png", "20deg": "verify_20.png"}


def set_arm(
    wanted_deg: npt.ArrayLike,
    zero_deg: npt.ArrayLike,
    step_deg: npt.ArrayLike,
    rng: np.random.Generator,
    quantised: bool = True,
) -> Array:
    """The true joint angles (5,) after the surgeon set the arm to ``wanted_deg`` by its LCD (module docstring)."""
    wanted = np.asarray(wanted_deg, dtype=np.float64)
    if not quantised:
        return wanted.copy()
    step = np.asarray(step_deg, dtype=np.float64)
    return nearest_on_grid(wanted, zero_deg, step) + rng.uniform(-0.5, 0.5, wanted.shape) * step


def verify_shots(
    session: Session, target: Targeting, theta_set_deg: npt.ArrayLike, index: int = 0
) -> tuple[dict[str, Shot], dict[str, ViewSelection]]:
    """The verify pair with the arm at ``theta_set_deg``: the C moved back to each pose again, and clicks.

    Args:
        session: the targeting's session.
        target: the targeting (its scene, base pose, entry and target).
        theta_set_deg: (5,) the arm's true angles as set.
        index: which verify round (independent random streams).

    Returns:
        (view name -> shot, view name -> the expert's clicks: markers, entry, target, raw px).

    Raises:
        PlannerError: a wrist marker or the entry/target would image outside a field.
    """
    rng = stream(session.seed, VERIFY_STREAM, index)
    theta = np.asarray(theta_set_deg, dtype=np.float64)
    markers_world = transform_points(
        target.T_world_base @ forward_kinematics(session.arm, theta), session.markers.centres_mm
    )
    bodies = (
        target.scene.bodies(session.T_world_bed)
        + bed_bodies(session.T_world_bed)
        + arm_bodies(session.arm, theta, target.T_world_base, session.markers)
    )
    sd = session.settings.click_sd_px
    shots, selections = {}, {}
    for name, _, _ in NOMINAL_VIEWS:
        pose = reposition(session, session.calibration_poses[name], rng)
        e = session.exposure(pose)
        points = e.raw_of_world(np.vstack([markers_world, target.entry_world_mm, target.target_world_mm]))
        r = np.hypot(*(points - np.asarray(e.field_centre_px)).T)
        if np.any(r > e.field_radius_px - FIELD_MARGIN_PX):
            raise PlannerError(f"verify image {name}: the wrist markers or the washers fall outside the field")
        shots[name] = Shot(render_image(bodies, e, session.settings.chain, rng, ("verify",)), pose, e)
        blobs = blob_centres_raw(e, markers_world, session.markers.diameters_mm)

        def click(xy: Array) -> tuple[float, float]:
            noisy = xy + rng.normal(0.0, sd, 2)
            return (round(float(noisy[0]), 1), round(float(noisy[1]), 1))

        selections[name] = ViewSelection(
            {m: click(b) for m, b in zip(session.markers.ids, blobs)}, click(points[4]), click(points[5])
        )
    return shots, selections
