"""The planning viewer: one case's ``PlanningSession`` served by viser, one ``Tab`` per browser tab.

The session (``session``) holds the workflow's state and does every computation through the
core; this module only wires it to viser: the shared 3D scene (``world``) and, for each client
that connects, its own panel, layout and camera (``tab``). Every session change is drawn in the
shared scene and in every tab, so a pick made in one tab shows in all; a reloaded tab is built
again from the session, so nothing is lost.
"""

from __future__ import annotations

from pathlib import Path

import viser

from planner3d.arm.readout_mapping import load_readout_mapping
from planner3d.errors import PlannerError
from planner3d.io.case import RecordedCase
from planner3d.readout.reader import JointReader
from planner3d.readout.simulator import SimulatedArm
from planner3d.viewer.hosts import http_url
from planner3d.viewer.live_arm import LiveArmFollower
from planner3d.viewer.session import Change, Event, PlanningSession
from planner3d.viewer.tab import Tab
from planner3d.viewer.world import World

PANEL_WIDTH_PX = 440


class PlannerViewer:
    """A viser server showing one recorded case.

    Args:
        case: the loaded case.
        host, port: where to serve (viser takes the next free port if ``port`` is taken).
        history_path: the rehearsal database (default: the user's data folder).
        rehearsal: start in rehearsal mode (expert picks hidden) if the case has ground truth.
    """

    def __init__(
        self,
        case: RecordedCase,
        host: str = "127.0.0.1",
        port: int = 8080,
        *,
        history_path: str | Path | None = None,
        rehearsal: bool = False,
    ) -> None:
        if case.precalibrated:  # issue 14 item 3: another tool's calibration, no arm: pick and triangulate points
            from planner3d.viewer.points import PointsSession
            from planner3d.viewer.points_tab import PointsTab, PointsWorld

            self.session, self._world_class, self._tab_class = PointsSession(case), PointsWorld, PointsTab
        else:
            self.session, self._world_class, self._tab_class = (
                PlanningSession(case, history_path=history_path, rehearsal=rehearsal),
                World,
                Tab,
            )
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        # No share button: viser's share URL would tunnel the patient images to the internet.
        self.server.gui.configure_theme(control_width="large", show_share_button=False, dark_mode=True)
        # Docked, the panel insets the canvas: the picking layout fills the space beside it.
        self.server.gui.main_panel.dock_right()
        self.server.gui.main_panel.set_width(PANEL_WIDTH_PX)
        self.world = self._world_class(self.server, self.session)
        self.tabs: dict[int, Tab] = {}
        self.live: LiveArmFollower | None = None
        self.simulated_arm: SimulatedArm | None = None
        self.session.subscribe(self._draw)
        self.server.on_client_connect(self._connect)
        self.server.on_client_disconnect(lambda client: self.tabs.pop(client.client_id, None))

    @property
    def url(self) -> str:
        """The address the server really got (viser moves to the next port when one is taken)."""
        return http_url(self.server.get_host(), self.server.get_port())  # IPv6 bracketed

    def stop(self) -> None:
        """Stop the live arm (and its simulator) and the server."""
        if self.live is not None:
            self.live.close()
        if self.simulated_arm is not None:
            self.simulated_arm.close()
        self.server.stop()

    def _connect(self, client: viser.ClientHandle) -> None:
        self.tabs[client.client_id] = self._tab_class(client, self.session, self.world)
        # the X-rays are on their way: now the slow part (snaps, or the bead search)
        self.session.prepare_in_background()

    def _draw(self, event: Event) -> None:
        """A session change: every tab (a click's pick and curve first), then the shared scene;
        the session's lock is not held."""
        for tab in list(self.tabs.values()):
            try:
                tab.refresh(event)
            except Exception:  # a tab that just closed must not stop the others
                if tab.client.client_id in self.server.get_clients():
                    raise
        if event.changes != {Change.CLICK}:  # a click's first answer is the picking layout's alone
            self.world.draw(event.changes)

    def start_live_arm(self, port: str | None = None) -> None:
        """Follow the arm on ``port`` (a device or pyserial URL); None: a simulated arm at the imaging angles."""
        if self.session.case.precalibrated:
            raise PlannerError(f"{self.session.case.folder}: a pre-calibrated case has no arm to follow")
        mapping = load_readout_mapping(self.session.case.arm_path())
        if port is None:
            self.simulated_arm = SimulatedArm(mapping, theta_deg=self.session.theta_imaging)
            port = self.simulated_arm.serve_tcp()
        self.session.live_step_deg = mapping.step_deg
        self.live = LiveArmFollower(JointReader(port, mapping), self.session.live_update)
