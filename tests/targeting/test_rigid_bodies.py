"""Rigid bodies across two frames with unknown correspondence: against a constructed truth."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from planner3d.errors import DegenerateConfigurationError
from planner3d.targeting.rigid_bodies import distance_changes, group_rigid_bodies


def scene(seed: int):
    """Three bones of 6, 5 and 4 beads (spread over ~10 mm each) moved differently, 0.02 mm noise,
    shuffled, two stray points in each frame."""
    rng = np.random.default_rng(seed)
    frames_a, frames_b, labels = [], [], []
    for k, n in enumerate((6, 5, 4)):
        beads = rng.uniform(-6, 6, size=(n, 3)) + [40.0 * k, 0.0, 0.0]
        R = Rotation.from_rotvec(rng.normal(0, 0.3, 3)).as_matrix()
        moved = beads @ R.T + rng.normal(0, 10, 3)
        frames_a.append(beads + rng.normal(0, 0.02, beads.shape))
        frames_b.append(moved + rng.normal(0, 0.02, beads.shape))
        labels += [k] * n
    A, B, labels = np.vstack(frames_a), np.vstack(frames_b), np.array(labels)
    order_b = rng.permutation(len(B))
    A = np.vstack([A, rng.uniform(-20, 100, (2, 3))])
    B = np.vstack([B[order_b], rng.uniform(-20, 100, (2, 3))])
    truth_b_of_a = {i: int(np.flatnonzero(order_b == i)[0]) for i in range(len(labels))}
    return A, B, labels, truth_b_of_a


def test_bodies_and_correspondences_are_recovered() -> None:
    for seed in range(3):
        A, B, labels, truth = scene(seed)
        bodies = group_rigid_bodies(A, B, tolerance_mm=0.3)
        assert sorted(len(b.index_a) for b in bodies) == [4, 5, 6]
        for body in bodies:
            assert len(set(labels[body.index_a])) == 1  # one bone per body
            assert all(truth[i] == j for i, j in zip(body.index_a, body.index_b))
            assert body.distance_rms_mm < 0.1


def test_owners_forbid_reusing_a_detection() -> None:
    A, B, labels, truth = scene(4)
    owners_a = np.arange(len(A))[:, None]
    owners_a[1] = owners_a[0]  # pretend points 0 and 1 were made from the same detection
    bodies = group_rigid_bodies(A, B, tolerance_mm=0.3, owners_a=owners_a)
    members = np.concatenate([b.index_a for b in bodies])
    assert not (0 in members and 1 in members)


def test_distance_changes_of_a_rigid_motion_are_zero() -> None:
    X = np.random.default_rng(0).normal(size=(5, 3))
    moved = X @ Rotation.from_rotvec([0.1, 0.2, 0.3]).as_matrix().T + 5.0
    np.testing.assert_allclose(distance_changes(X, moved), 0.0, atol=1e-12)


def test_two_identical_frames_stop_at_the_first_full_consensus() -> None:
    A, _, _, _ = scene(5)
    bodies = group_rigid_bodies(A, A, tolerance_mm=0.3)
    assert len(bodies) == 1 and len(bodies[0].index_a) == len(A)
    assert np.array_equal(bodies[0].index_a, bodies[0].index_b)


def test_a_search_with_too_many_coincident_distances_is_refused(monkeypatch) -> None:
    """A lattice (every distance repeated many times) against a turned copy plus strays: the
    search would try a great many motions; it stops at the bound with a reason instead."""
    import planner3d.targeting.rigid_bodies as rigid_bodies

    monkeypatch.setattr(rigid_bodies, "MAX_MOTIONS", 300)
    grid = np.stack(np.meshgrid(*(np.arange(3) * 2.5,) * 3), axis=-1).reshape(-1, 3)
    rng = np.random.default_rng(1)
    turned = grid @ Rotation.from_rotvec([0.3, 0.1, 0.2]).as_matrix().T + rng.uniform(0, 6, (1, 3))
    strays = rng.uniform(0, 5, (6, 3))
    with pytest.raises(DegenerateConfigurationError, match="candidate motions"):
        group_rigid_bodies(np.vstack([grid, strays]), np.vstack([turned, strays + 1.0]), tolerance_mm=1.0)
