"""A trainee's rehearsal copy of a recorded case (selections removed, ground truth kept)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from planner3d.errors import PlannerError
from planner3d.io.case.load import load_case
from planner3d.io.case.model import RecordedCase
from planner3d.io.case.write import case_files, write_case

TRAINEE_TITLE = " (trainee copy)"


def trainee_copy(
    source: str | Path, destination: str | Path, *, share_calibration: bool = True, overwrite: bool = False
) -> RecordedCase:
    """A rehearsal copy of a case: selections removed, ground truth kept (for scoring).

    Args:
        source: the expert's case folder.
        destination: the new case folder.
        share_calibration: when the destination is a sibling of the source, take the calibration
            images through ``calibration_from`` instead of copying them.
        overwrite: replace an existing destination.

    Returns:
        the copy, as read back.
    """
    source, destination = Path(source), Path(destination)
    case = load_case(source)
    files = case_files(case)
    views = case.views
    calibration_from = case.calibration_from
    same_parent = source.resolve().parent == destination.resolve().parent
    if calibration_from is None and share_calibration and same_parent:
        calibration_from = source.name
        views = tuple(replace(v, calibration_image=None, second_calibration_image=None) for v in views)
        for v in case.views:
            files.pop(v.calibration_image, None)  # type: ignore[arg-type]
            files.pop(v.second_calibration_image, None)  # type: ignore[arg-type]
    elif calibration_from is not None and not same_parent:
        raise PlannerError(
            f"{source}: takes its calibration from {calibration_from!r}; its trainee copy must be a sibling folder"
        )
    title = case.title if case.title.endswith(TRAINEE_TITLE) else case.title + TRAINEE_TITLE
    copy = replace(case, title=title, selections=None, views=views, calibration_from=calibration_from, folder=None)
    return write_case(copy, destination, files, overwrite=overwrite)
