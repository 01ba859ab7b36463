"""The viewer's live arm mode: the URDF follows the arm's read-out, joint by joint against the plan.

``LiveArmFollower`` polls a ``JointReader`` at ``rate_hz`` (25 Hz by default, the firmware streams
at 50 Hz) in a daemon thread and hands every reading to a callback (the viewer moves its live
URDF and refreshes the joint table). ``joint_table_html`` is the table itself: per joint the
target, the current angle and the difference, green once within one read-out count.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from planner3d.arm.description import N_JOINTS
from planner3d.readout.reader import JointReader, Reading

#: How often the viewer follows the arm, Hz (issue 7: at least 20).
FOLLOW_RATE_HZ = 25.0


def within_one_count(
    target_deg: npt.ArrayLike, current_deg: npt.ArrayLike, step_deg: npt.ArrayLike
) -> npt.NDArray[np.bool_]:
    """Per joint (5,): is the current angle within one read-out count of the target?"""
    difference = np.abs(np.asarray(current_deg, dtype=np.float64) - np.asarray(target_deg, dtype=np.float64))
    return difference <= np.asarray(step_deg, dtype=np.float64) * (1.0 + 1e-9)


def joint_table_html(
    target_deg: npt.ArrayLike | None,
    current_deg: npt.ArrayLike | None,
    step_deg: npt.ArrayLike,
    status: str,
    digits: list[int] | None = None,
) -> str:
    """An HTML table: joint, target, current, difference; a row turns green within one count.

    Args:
        target_deg: shape (5,), the angles to dial (the LCD reading of the plan), or None before a plan.
        current_deg: shape (5,), the live angles, or None while the link is not live.
        step_deg: shape (5,), one read-out count per joint, degrees.
        status: the link status line shown above the table.
        digits: decimals per joint, as the LCD shows them (default 2).
    """
    digits = digits or [2] * 5
    rows = []
    for i in range(N_JOINTS):
        target = None if target_deg is None else float(np.asarray(target_deg)[i])
        current = None if current_deg is None else float(np.asarray(current_deg)[i])
        colour = "inherit"
        difference = "–"
        if target is not None and current is not None:
            difference = f"{current - target:+.{digits[i]}f}"
            close = within_one_count([target], [current], [np.asarray(step_deg)[i]])[0]
            colour = "#1a9e3a" if close else "#c0392b"
        d = digits[i]
        cells = [
            f"θ{i + 1}",
            "–" if target is None else f"{target:.{d}f}",
            "–" if current is None else f"{current:.{d}f}",
            difference,
        ]
        rows.append(
            f'<tr style="color:{colour}">' + "".join(f"<td style='padding:0 8px'>{c}</td>" for c in cells) + "</tr>"
        )
    header = (
        "<tr>"
        + "".join(f"<th style='padding:0 8px'>{h}</th>" for h in ("joint", "target °", "current °", "diff °"))
        + "</tr>"
    )
    return f"<div style='font-size:0.85em'><p>{status}</p><table>{header}{''.join(rows)}</table></div>"


class LiveArmFollower:
    """Calls ``on_reading(reading)`` at ``rate_hz`` with the reader's latest reading, in a daemon thread.

    Args:
        reader: the joint reader (owned by the follower: closed by ``close``).
        on_reading: the callback; an exception in it is kept in ``last_error`` and the loop goes on.
        rate_hz: how often.
    """

    def __init__(
        self, reader: JointReader, on_reading: Callable[[Reading], None], rate_hz: float = FOLLOW_RATE_HZ
    ) -> None:
        self.reader = reader
        self.updates = 0
        self.last_error: Exception | None = None
        self._on_reading = on_reading
        self._period_s = 1.0 / rate_hz
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="LiveArmFollower", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.reader.close()

    def _run(self) -> None:
        next_s = time.monotonic()
        while not self._stop.is_set():
            try:
                self._on_reading(self.reader.latest())
                self.updates += 1
            except Exception as exc:  # noqa: BLE001 - a drawing error must not stop the follower
                self.last_error = exc
            next_s += self._period_s
            self._stop.wait(max(0.0, next_s - time.monotonic()))
