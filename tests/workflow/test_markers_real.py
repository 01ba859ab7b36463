"""``planner3d markers`` on real biplane X-rays, checked against physics rather than our own output.

The bundled real frames (Autoscoper sample data: a wrist with implanted tantalum beads, XMALab's
calibration) carry no 3D truth. What physics guarantees instead: a bead seen in both views lies
on the epipolar lines (up to the calibration's own residual, ~0.2-1.2 px in the data's README),
and beads of one bone keep their distances between frames 0002 and 0099. Each detection is drawn
on the images (``tests/artifacts/real-markers-*.png``, looked at when the detector was tuned).
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from planner3d.cli import main
from planner3d.io.case import load_case
from planner3d.paths import assets_dir, repository_root
from planner3d.workflow.markers import epipolar_distances, rigid_frame_pair
from planner3d.workflow.precalibrated import precalibrated_views

FRAMES = ("real-wrist-0002", "real-wrist-0099")
ARTIFACTS = repository_root() / "tests" / "artifacts"
#: The lead letters burned into the images (read off them): no marker may be reported there.
LETTERS_PX = {"cam01": (1630.0, 872.0), "cam02": (55.0, 840.0)}


@pytest.fixture(scope="module")
def pair():
    return rigid_frame_pair(*(load_case(assets_dir() / "cases" / name) for name in FRAMES))


def test_matched_beads_sit_on_each_others_epipolar_lines(pair) -> None:
    for result in pair.results:
        epipolar = np.array([m.epipolar_px for m in result.matched])
        assert len(epipolar) >= 6
        assert np.median(epipolar) < 0.8 and epipolar.max() < 1.5
        reprojection = np.array([m.reprojection_px for m in result.matched])
        assert np.all(reprojection <= epipolar)  # the optimal point splits the residual between the views


def test_beads_of_one_bone_keep_their_distances_between_frames(pair) -> None:
    sizes = sorted((len(b.index_a) for b in pair.bodies), reverse=True)
    assert len(sizes) >= 3 and sum(sizes) >= 12, sizes  # radius, ulna, metacarpal
    for body in pair.bodies:
        assert body.distance_rms_mm < 0.1 and body.fit_rms_mm < 0.15
    # different bodies really move differently: carrying one body's beads by another's motion fails
    for k, body in enumerate(pair.bodies):
        for other in pair.bodies[k + 1 :]:
            X_a = np.array([pair.candidates[0][i].world_mm for i in body.index_a])
            X_b = np.array([pair.candidates[1][i].world_mm for i in body.index_b])
            moved = X_a @ other.T_b_a[:3, :3].T + other.T_b_a[:3, 3]
            assert np.sqrt(np.mean(np.sum((moved - X_b) ** 2, axis=1))) > 1.0


def test_rigidity_confirms_the_unambiguous_matches(pair) -> None:
    for result, confirmed, contradicted in zip(pair.results, pair.confirmed, pair.contradicted):
        assert contradicted == 0
        assert confirmed >= 0.8 * len(result.matched)


def test_every_detection_is_a_bead(pair) -> None:
    """Most detections have a partner near their epipolar line in the other view (a bead seen by
    both cameras); the rest are beads hidden behind another or on a clipped background in the other
    view. Noise, bone edges or letters would have no partner. None lies on a lead letter."""
    for name, result in zip(FRAMES, pair.results):
        views = precalibrated_views(load_case(assets_dir() / "cases" / name))
        names = list(views)
        a, b = (result.detections[n] for n in names)
        to_a, to_b = epipolar_distances(a.centres_px, b.centres_px, views[names[0]], views[names[1]])
        near = (to_a < 3.0) & (to_b < 3.0)
        orphans = int((~near.any(axis=1)).sum() + (~near.any(axis=0)).sum())
        assert orphans <= 0.15 * (len(a) + len(b)), (name, orphans)
        for n in names:
            d = result.detections[n]
            assert 10 <= len(d) <= 25
            assert np.all(np.linalg.norm(d.centres_px - LETTERS_PX[n], axis=1) > 40.0)
            assert np.all((d.radii_px > 1.5) & (d.radii_px < 4.0))
        draw(name, load_case(assets_dir() / "cases" / name), result)


def draw(name: str, case, result) -> None:
    """The detections on the images: green matched, yellow ambiguous, red neither; blue ring: clipped background."""
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    matched = {(n, tuple(m.px[n])) for m in result.matched for n in m.px}
    ambiguous = {(v, i) for v, i, _ in result.ambiguous}
    for n, d in result.detections.items():
        image = cv2.cvtColor(case.load_image(n, "target"), cv2.COLOR_GRAY2BGR)
        for i, (c, r, clipped) in enumerate(zip(d.centres_px, d.radii_px, d.clipped)):
            colour = (0, 200, 0) if (n, tuple(c)) in matched else (0, 220, 255) if (n, i) in ambiguous else (0, 0, 255)
            centre = (int(round(c[0])), int(round(c[1])))
            cv2.circle(image, centre, int(round(r)) + 5, colour, 1)
            if clipped:
                cv2.circle(image, centre, int(round(r)) + 8, (255, 0, 0), 1)
        cv2.imwrite(str(ARTIFACTS / f"real-markers-{name}-{n}.png"), image)


def test_markers_command_prints_the_contract(capsys) -> None:
    assert main(["markers", str(assets_dir() / "cases" / FRAMES[1]), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert set(data["views"]) == {"cam01", "cam02"}
    assert all(len(v["markers_px"]) >= 10 for v in data["views"].values())
    for m in data["matched"]:
        assert set(m["px"]) == {"cam01", "cam02"} and len(m["world_mm"]) == 3
        assert m["epipolar_px"] >= 0 and m["reprojection_px"] >= 0


def test_markers_command_takes_the_size_in_pixels(capsys) -> None:
    assert main(["markers", str(assets_dir() / "cases" / FRAMES[1]), "--json", "--diameter-px", "30"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert all(len(v["markers_px"]) <= 2 for v in data["views"].values())  # nothing that large is round and filled
    assert main(["markers", str(assets_dir() / "cases" / FRAMES[1]), "--diameter-mm", "-1"]) == 2
