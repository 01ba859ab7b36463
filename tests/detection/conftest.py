"""Fixtures of the detection tests: simulated target images with their ground truth."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest


@dataclass(frozen=True, eq=False)
class TargetView:
    """One simulated target image and its truth (raw px), from the simulator's own case record.

    Attributes:
        image: (H, W) uint8.
        entry_px, target_px: (2,) noiseless raw pixels of the true entry and target.
        entry_click_px, target_click_px: (2,) the simulated expert's clicks (about 1 px of noise).
        marker_centres_px: (4, 2) images of the wrist markers' centres.
        marker_clicks_px: (4, 2) the expert's marker clicks, same order.
    """

    image: np.ndarray
    entry_px: np.ndarray
    target_px: np.ndarray
    entry_click_px: np.ndarray
    target_click_px: np.ndarray
    marker_centres_px: np.ndarray
    marker_clicks_px: np.ndarray


@pytest.fixture(scope="session")
def target_views():
    """A factory: ``target_views(scene, seed, **options)`` -> {view name: TargetView}, made once per session.

    Only the targeting is rendered (no calibration images: twice as fast). The truth is defined
    as a simulated case's ``ground_truth.views[...]`` defines it: the true exposure's raw-pixel
    image (``Exposure.raw_of_world``) of the true entry, target and marker centres; the clicks are
    the simulated expert's selections.
    """
    from planner3d.simulate.library import GYRO_OFFSET_MM, make_scene
    from planner3d.arm.kinematics import forward_kinematics
    from planner3d.simulate.scene import transform
    from planner3d.simulate.theatre import draw_session, targeting

    made: dict = {}

    def make(scene: str, seed: int, **options) -> dict[str, TargetView]:
        key = (scene, seed, tuple(sorted(options.items())))
        if key not in made:
            session = draw_session(seed, None)
            shot = targeting(session, make_scene(scene, session, **options), 0, GYRO_OFFSET_MM[scene])
            markers_world = transform(
                shot.T_world_base @ forward_kinematics(session.arm, shot.theta_true_deg), session.markers.centres_mm
            )
            views = {}
            for name, selection in shot.selections.items():
                exposure = shot.shots[name].exposure
                entry_px, target_px = exposure.raw_of_world(np.vstack([shot.entry_world_mm, shot.target_world_mm]))
                views[name] = TargetView(
                    image=shot.shots[name].image,
                    entry_px=entry_px,
                    target_px=target_px,
                    entry_click_px=np.asarray(selection.entry),
                    target_click_px=np.asarray(selection.target),
                    marker_centres_px=exposure.raw_of_world(markers_world),
                    marker_clicks_px=np.array([selection.wrist_markers[m] for m in session.markers.ids]),
                )
            made[key] = views
        return made[key]

    return make
