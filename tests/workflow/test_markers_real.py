"""``planner3d markers`` on real biplane X-rays, checked against physics rather than our own output.

The bundled real frames (Autoscoper sample data: a wrist with implanted tantalum beads, XMALab's
calibration) carry no 3D truth. What physics guarantees instead: a bead seen in both views lies
on the epipolar lines (up to the calibration's own residual, ~0.2-1.2 px in the data's README),
and beads of one bone keep their distances between frames 0002 and 0099. Each detection is drawn
on the images (``tests/artifacts/real-markers-*.png``, looked at when the detector was tuned).
"""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest

from planner3d.bench.real import compare_with_reference
from planner3d.cli import main
from planner3d.io.case import load_case
from planner3d.paths import assets_dir, repository_root
from planner3d.workflow.marker_frames import DECISION_SIGMAS, MIN_SIGMA_MM, frame_candidates, track_candidates
from planner3d.workflow.markers import epipolar_distances, pair_consistency
from planner3d.workflow.precalibrated import precalibrated_views

FRAMES = ("real-wrist-0002", "real-wrist-0099")
ARTIFACTS = repository_root() / "tests" / "artifacts"
#: The lead letters burned into the images (read off them): no marker may be reported there.
LETTERS_PX = {"cam01": (1630.0, 872.0), "cam02": (55.0, 840.0)}
#: Beads seen by both cameras in each frame (counted on the images, ``tests/artifacts/real-tracks-*.png``).
BEADS = 17


@pytest.fixture(scope="module")
def frames():
    return tuple(frame_candidates(load_case(assets_dir() / "cases" / name)) for name in FRAMES)


@pytest.fixture(scope="module")
def tracking(frames):
    return track_candidates(frames)


def test_matched_beads_sit_on_each_others_epipolar_lines(frames) -> None:
    for f in frames:
        epipolar = np.array([m.epipolar_px for m in f.result.matched])
        assert len(epipolar) >= 6
        assert np.median(epipolar) < 0.8 and epipolar.max() < 1.5
        reprojection = np.array([m.reprojection_px for m in f.result.matched])
        assert np.all(reprojection <= epipolar)  # the optimal point splits the residual between the views


def test_beads_of_one_bone_keep_their_distances_between_frames(tracking) -> None:
    bodies = [body for bone in tracking.bones for _, body in bone.pairs]
    sizes = sorted((len(b.index_a) for b in bodies), reverse=True)
    assert len(sizes) >= 3 and sum(sizes) >= 12, sizes  # radius, ulna, metacarpal
    for body in bodies:
        assert body.distance_rms_mm < 0.1 and body.fit_rms_mm < 0.15
    # different bodies really move differently: carrying one body's beads by another's motion fails
    points = [f.points() for f in tracking.frames]
    for k, body in enumerate(bodies):
        for other in bodies[k + 1 :]:
            moved = points[0][body.index_a] @ other.T_b_a[:3, :3].T + other.T_b_a[:3, 3]
            assert np.sqrt(np.mean(np.sum((moved - points[1][body.index_b]) ** 2, axis=1))) > 1.0


def test_one_frame_alone_refuses_what_it_cannot_decide(frames) -> None:
    for f in frames:
        assert f.result.ambiguous and len(f.result.matched) < BEADS
        assert len(f.result.matched) + len({(v, i) for v, i, _ in f.result.ambiguous if v == "cam01"}) == BEADS


def test_two_frames_match_every_bead_and_swap_none_against_the_reference(tracking) -> None:
    """The reference pairs each frame from that frame alone, from the signed epipolar residuals
    (``bench.real.differential_epipolar_pairing``): no rigidity, no second frame. Ours pairs by
    rigidity over the two frames. Both must pair every bead, and pair it alike."""
    for k, f in enumerate(tracking.frames):
        assert all(len(d) == BEADS for d in f.result.detections.values())
        counts = compare_with_reference(tracking, k)
        assert counts.pop("smallest_margin_px2") > 0.05  # px²: the reference is decided, not a coin toss
        assert counts == {"reference": BEADS, "ours": BEADS, "agree": BEADS, "swapped": 0, "reference_only": 0}
        assert not tracking.undecided(k)


def test_every_decision_carries_its_rigid_evidence(tracking) -> None:
    assert len(tracking.decisions) >= 20
    bones = {b.id: b for b in tracking.bones}
    for d in tracking.decisions:
        assert d.chosen is not None and d.body in bones
        own = d.miss_mm[d.candidates.index(d.chosen)]
        sigma = max(body.fit_rms_mm for _, body in bones[d.body].pairs)
        assert own <= tracking.tolerance_mm
        assert all(
            m > own + DECISION_SIGMAS * max(sigma, MIN_SIGMA_MM)
            for c, m in zip(d.candidates, d.miss_mm)
            if c != d.chosen
        )
    # the tracks: one id per bead, in both frames, each in one bone
    for k in (0, 1):
        ids = [t for _, t, _ in tracking.matched(k)]
        assert sorted(ids) == list(range(1, BEADS + 1))
    assert sorted(t for b in tracking.bones for t in b.tracks) == list(range(1, BEADS + 1))


def test_the_same_frame_twice_decides_nothing(frames) -> None:
    """Identical frames carry every pairing, ghosts too, by the identity: rigidity says nothing."""
    same = track_candidates((frames[0], frames[0]))
    assert same.decisions and all(d.chosen is None for d in same.decisions)
    assert len(same.matched(0)) == len(frames[0].result.matched)


def test_a_pair_with_its_calibration_files_exchanged_says_so(frames) -> None:
    f = frames[1]
    names = f.names
    a, b = (f.result.detections[n].centres_px for n in names)
    assert pair_consistency(names, f.views, a, b, 1.5) == ()
    exchanged = {names[0]: f.views[names[1]], names[1]: f.views[names[0]]}
    (reason,) = pair_consistency(names, exchanged, a, b, 1.5)
    assert "look exchanged" in reason and names[0] in reason


def test_every_detection_is_a_bead(frames) -> None:
    """Most detections have a partner near their epipolar line in the other view (a bead seen by
    both cameras); the rest are beads hidden behind another or on a clipped background in the other
    view. Noise, bone edges or letters would have no partner. None lies on a lead letter."""
    for name, f in zip(FRAMES, frames):
        result = f.result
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


#: One colour per bone (BGR), and for beads in no bone.
BONE_COLOURS = ((0, 200, 0), (255, 160, 0), (255, 0, 255), (0, 160, 255))
LOOSE = (0, 0, 255)


#: Bone close-ups: margin around the bone's beads, px, and the enlargement.
CLOSE_UP_MARGIN_PX, CLOSE_UP_SCALE = 25, 4


def test_draw_every_match_over_the_frames(tracking) -> None:
    """Every match of every frame drawn on both views: a ring per bead in its bone's colour (thick:
    decided by rigidity) and its track id, the same number on the same bead in all four images;
    per bone a close-up, enlarged. Looked at: ``tests/artifacts/real-tracks-*.png``."""
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    for k, f in enumerate(tracking.frames):
        for n in f.names:
            image = cv2.cvtColor(f.case.load_image(n, "target"), cv2.COLOR_GRAY2BGR)
            beads = [(m.px[n], track, tracking.track_bone.get(track), how) for m, track, how in tracking.matched(k)]
            assert cv2.imwrite(str(ARTIFACTS / f"real-tracks-{FRAMES[k]}-{n}.png"), mark(image, beads, (0, 0), 1))
            for bone in tracking.bones:
                mine = [b for b in beads if b[2] == bone.id]
                low = np.min([b[0] for b in mine], axis=0).astype(int) - CLOSE_UP_MARGIN_PX
                high = np.max([b[0] for b in mine], axis=0).astype(int) + CLOSE_UP_MARGIN_PX
                low = np.maximum(low, 0)
                crop = cv2.resize(
                    image[low[1] : high[1], low[0] : high[0]],
                    None,
                    fx=CLOSE_UP_SCALE,
                    fy=CLOSE_UP_SCALE,
                    interpolation=cv2.INTER_CUBIC,
                )
                name = f"real-tracks-{FRAMES[k]}-{n}-bone{bone.id}.png"
                assert cv2.imwrite(str(ARTIFACTS / name), mark(crop, mine, tuple(low), CLOSE_UP_SCALE))


def mark(image: np.ndarray, beads: list, origin: tuple[int, int], scale: int) -> np.ndarray:
    """Rings and track ids on a copy of ``image``: its pixel (0, 0) is ``origin``, enlarged ``scale``."""
    out = image.copy()
    for px, track, bone, how in beads:
        colour = BONE_COLOURS[(bone - 1) % len(BONE_COLOURS)] if bone else LOOSE
        x, y = (int(round((v - o + 0.5) * scale - 0.5)) for v, o in zip(px, origin))
        cv2.circle(out, (x, y), 3 * scale + 4, colour, 1 if how == "epipolar" else 2)
        label = str(track or "?")
        corner = (x - 5 * len(label), y - 3 * scale - 8)  # centred above the ring: close pairs stay readable
        cv2.putText(out, label, corner, cv2.FONT_HERSHEY_SIMPLEX, 0.5, colour, 1)
    return out


def test_markers_over_two_frames_prints_tracks_bones_and_evidence(capsys) -> None:
    cases = [str(assets_dir() / "cases" / name) for name in FRAMES]
    assert main(["markers", *cases, "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert set(data) == {"frames", "bodies", "rigid_tolerance_mm"}
    assert [f["case"] for f in data["frames"]] == cases
    for frame in data["frames"]:
        assert {"views", "matched", "ambiguous", "epipolar_gate_px", "epipolar_px"} <= set(frame)
        assert len(frame["matched"]) == BEADS and frame["ambiguous"] == []
        assert {m["decided_by"] for m in frame["matched"]} == {"epipolar", "rigidity"}
        assert sorted(m["track"] for m in frame["matched"]) == list(range(1, BEADS + 1))
        for d in frame["decisions"]:
            chosen = [c for c in d["candidates"] if c["chosen"]]
            assert d["decided"] and len(chosen) == 1 and len(d["candidates"]) >= 2
            assert all(c["rigid_miss_mm"] > chosen[0]["rigid_miss_mm"] for c in d["candidates"] if not c["chosen"])
    assert sorted(len(b["tracks"]) for b in data["bodies"]) == [5, 6, 6]


def test_markers_on_a_case_with_its_images_exchanged_says_so(tmp_path, capsys) -> None:
    folder = tmp_path / "swapped"
    shutil.copytree(assets_dir() / "cases" / FRAMES[1], folder)
    case = json.loads((folder / "case.json").read_text())
    first, second = case["views"]
    first["target_image"], second["target_image"] = second["target_image"], first["target_image"]
    (folder / "case.json").write_text(json.dumps(case))
    assert main(["markers", str(folder), "--json"]) == 0
    out, err = capsys.readouterr()
    (reason,) = json.loads(out)["reasons"]
    assert "look exchanged" in reason and "look exchanged" in err


def test_markers_command_prints_the_contract(capsys) -> None:
    assert main(["markers", str(assets_dir() / "cases" / FRAMES[1]), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert set(data) == {"views", "matched", "ambiguous", "epipolar_gate_px", "epipolar_px", "reasons"}
    assert data["reasons"] == []
    assert set(data["views"]) == {"cam01", "cam02"}
    assert all(len(v["markers_px"]) >= 10 for v in data["views"].values())
    for m in data["matched"]:
        assert set(m["px"]) == {"cam01", "cam02"} and len(m["world_mm"]) == 3
        assert m["epipolar_px"] >= 0 and m["reprojection_px"] >= 0


def test_markers_command_takes_the_size_in_pixels(capsys) -> None:
    assert main(["markers", str(assets_dir() / "cases" / FRAMES[1]), "--json", "--diameter-px", "30"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert all(len(v["markers_px"]) <= 2 for v in data["views"].values())  # nothing that large is round and filled
    with pytest.raises(SystemExit) as refused:  # argparse refuses it by the option's name
        main(["markers", str(assets_dir() / "cases" / FRAMES[1]), "--diameter-mm", "-1"])
    assert refused.value.code == 2


def test_markers_over_frames_refuses_a_tolerance_out_of_range(capsys) -> None:
    cases = [str(assets_dir() / "cases" / name) for name in FRAMES]
    for bad in ("nan", "inf", "0", "-1"):  # not a tolerance at all: argparse refuses it, naming the option
        with pytest.raises(SystemExit) as refused:
            main(["markers", *cases, "--rigid-tolerance-mm", bad])
        assert refused.value.code == 2
        assert "--rigid-tolerance-mm" in capsys.readouterr().err
    assert main(["markers", *cases, "--rigid-tolerance-mm", "5"]) == 2  # a number, too large for beads of one bone
    assert "rigid tolerance" in capsys.readouterr().err


def test_markers_over_frames_of_different_views_is_refused(tmp_path, capsys) -> None:
    folder = tmp_path / "renamed"
    shutil.copytree(assets_dir() / "cases" / FRAMES[1], folder)
    case = json.loads((folder / "case.json").read_text())
    case["views"][0]["name"] = "lateral"
    (folder / "case.json").write_text(json.dumps(case))
    assert main(["markers", str(assets_dir() / "cases" / FRAMES[0]), str(folder)]) == 2
    err = capsys.readouterr().err
    assert "same views" in err and "lateral" in err
