"""The simulated surgeon after planning: set the arm by its LCD, take the verify pair (thesis 7.1, 7.4.4).

Thin helpers on the simulator's public API (``planner3d.simulate.theatre``), for the accuracy
benchmark and the verification tests; the simulator itself has no "set the arm" step. It drives
the workflow (``workflow.verify``), so it sits above it, with the benchmarks.

Setting the arm: for each joint the surgeon turns it until the LCD shows the reading closest to
the planner's displayed angle. The LCD's readings lie on the read-out grid
``zero + k * step`` (``theatre.read_out``); the true angle then lies anywhere within that count,
uniformly (where in the count the hand stops is the setting error). With quantisation switched
off the joint is set exactly to the wanted angle.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import numpy.typing as npt

from planner3d.arm.kinematics import forward_kinematics
from planner3d.arm.readout_mapping import nearest_on_grid
from planner3d.errors import PlannerError
from planner3d.geometry.transforms import transform_points
from planner3d.io.case import RecordedCase, ViewSelection, case_files, write_case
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
from planner3d.workflow.verify import VERIFY_KEY, VerifyBlock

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


def write_verify_case(
    source: RecordedCase,
    folder: str | Path,
    shots: dict[str, Shot],
    selections: dict[str, ViewSelection],
    theta_read_deg: npt.ArrayLike,
    theta_true_deg: npt.ArrayLike | None = None,
) -> RecordedCase:
    """A new case folder: ``source`` (never modified) plus its ``verify`` block and images, written atomically.

    Args:
        source: a loaded case (its files are copied).
        folder: the new case folder (must not exist).
        shots, selections: from ``verify_shots``.
        theta_read_deg: (5,) the LCD reading at the verify images.
        theta_true_deg: (5,) the true angles, kept as the block's ground truth (or None).
    """
    if source.calibration_from is not None:
        raise PlannerError(
            f"{source.folder}: takes its calibration from {source.calibration_from!r}; write verify cases of self-calibrated cases"
        )
    files: dict = dict(case_files(source))
    for name, shot in shots.items():
        files[VERIFY_IMAGES[name]] = shot.image
    block = VerifyBlock(
        images={name: VERIFY_IMAGES[name] for name in shots},
        joint_angles_deg=tuple(round(float(v), 4) for v in np.asarray(theta_read_deg)),
        selections=selections,
        true_joint_angles_deg=None if theta_true_deg is None else tuple(float(v) for v in np.asarray(theta_true_deg)),
    )
    case = replace(source, extra={**source.extra, VERIFY_KEY: block.to_json()}, folder=None)
    return write_case(case, folder, files)
