"""The simulated surgeon after planning: the verify pair written into a case (thesis 7.1, 7.4.4).

Setting the arm by its LCD and taking the verify pair are simulated in ``simulate.verify_pair``
(re-exported here: the bundled library makes a verification case with them too); writing the pair
as a case's ``verify`` block needs the workflow's block format, so it sits above the workflow, with
the benchmarks.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import numpy.typing as npt

from planner3d.errors import PlannerError
from planner3d.io.case import RecordedCase, ViewSelection, case_files, write_case
from planner3d.simulate.theatre import Shot
from planner3d.simulate.verify_pair import SET_STREAM, VERIFY_IMAGES, VERIFY_STREAM, set_arm, verify_shots
from planner3d.workflow.verify import VERIFY_KEY, VerifyBlock

__all__ = ["SET_STREAM", "VERIFY_IMAGES", "VERIFY_STREAM", "set_arm", "verify_shots", "write_verify_case"]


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
            f"{source.folder}: takes its calibration from {source.calibration_from!r}; write verify cases of "
            "self-calibrated cases"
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
