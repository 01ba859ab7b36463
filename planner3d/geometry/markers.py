"""Marker sets: named spherical markers with known centres in one rigid frame.

Two are used: the calibration object's 35 steel spheres (world frame, grouped
by perspex level) and the wrist's four markers M1-M4 (wrist frame = DH frame 5, grouped by the
lines l1 = M3 -> M4 and l2 = M2 -> M1, thesis Figure 5.4). ``planner3d.io.marker_files`` reads them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from planner3d.errors import PlannerError

#: The wrist markers' names, in the order registration uses them (thesis Figure 5.4).
MARKER_IDS = ("M1", "M2", "M3", "M4")


@dataclass(frozen=True, eq=False)
class MarkerSet:
    """Named spherical markers with known centres in one rigid frame.

    Attributes:
        ids: marker names, in file order (``"0"``…``"34"`` or ``"M1"``…``"M4"``).
        centres_mm: shape (N, 3), sphere centres in the file's frame, mm.
        diameters_mm: shape (N,), sphere diameters, mm.
        groups: per marker the ``level`` (calibration object) or ``line`` (wrist markers) column,
            ``""`` where the file has neither.
        source: the file it was read from (for messages).
    """

    ids: tuple[str, ...]
    centres_mm: npt.NDArray[np.float64]
    diameters_mm: npt.NDArray[np.float64]
    groups: tuple[str, ...]
    source: str = ""

    def __len__(self) -> int:
        return len(self.ids)

    def index(self, marker_id: str) -> int:
        """Row of ``marker_id``; PlannerError naming the known ids if absent."""
        try:
            return self.ids.index(marker_id)
        except ValueError:
            raise PlannerError(
                f"{self.source or 'marker set'}: no marker named {marker_id!r} (known: {', '.join(self.ids)})"
            ) from None

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, MarkerSet):
            return NotImplemented
        return (
            self.ids == other.ids
            and self.groups == other.groups
            and np.array_equal(self.centres_mm, other.centres_mm)
            and np.array_equal(self.diameters_mm, other.diameters_mm)
        )


def wrist_marker_centres(markers: MarkerSet) -> npt.NDArray[np.float64]:
    """The marker file's M1, M2, M3, M4 centres in that order, shape (4, 3), wrist frame, mm."""
    return markers.centres_mm[[markers.index(m) for m in MARKER_IDS]]
