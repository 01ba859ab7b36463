"""Chord lengths against a brute-force oracle: the inside-test sampled densely along each ray."""

from __future__ import annotations

import numpy as np
import pytest

from planner3d.geometry.transforms import transform_from
from planner3d.simulate.raycast import box, ellipsoid, half_cylinder_shell, ring, rod, sphere, tube

SOURCE = np.array([3.0, -2.0, -745.0])
STEP = 0.002  # mm


def _rays(target: np.ndarray, spread_mm: float, n: int, seed: int) -> np.ndarray:
    aim = target + np.random.default_rng(seed).uniform(-spread_mm, spread_mm, (n, 3))
    d = aim - SOURCE
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def _sampled_chord(inside, dirs: np.ndarray, t0: float, t1: float) -> np.ndarray:
    t = np.arange(t0, t1, STEP) + STEP / 2
    out = []
    for d in dirs:
        out.append(inside(SOURCE + t[:, None] * d).sum() * STEP)
    return np.array(out)


def _rot(seed: int) -> np.ndarray:
    q, _ = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


CENTRE = np.array([10.0, -5.0, -80.0])


def _cases():
    R = _rot(3)
    n = R[:, 2]
    ax = np.array([12.0, 5.0, 3.0])
    T = transform_from(R, CENTRE)
    local = lambda x: (x - CENTRE) @ R  # noqa: E731
    yield "sphere", sphere("s", CENTRE, 5.0, 1.0), lambda x: np.linalg.norm(x - CENTRE, axis=1) <= 2.5
    yield "ellipsoid", ellipsoid("e", CENTRE, R, ax, 1.0), lambda x: np.sum((local(x) / ax) ** 2, axis=1) <= 1
    yield "box", box("b", T, (20.0, 10.0, 6.0), 1.0), lambda x: np.all(np.abs(local(x)) <= [10.0, 5.0, 3.0], axis=1)

    def in_tube(x):
        p = local(x)
        return (np.all(np.abs(p) <= [15.0, 15.0, 20.0], axis=1)) & ~np.all(np.abs(p[:, :2]) <= 12.0, axis=1)

    yield "tube", tube("t", T, 30.0, 40.0, 3.0, 1.0), in_tube

    def in_washer(x):
        v = x - CENTRE
        h = v @ n
        r = np.linalg.norm(v - np.outer(h, n), axis=1)
        return (np.abs(h) <= 0.8) & (r >= 4.0) & (r <= 8.0)

    yield "washer", ring("w", CENTRE, n, 8.0, 16.0, 1.6, 1.0), in_washer

    a, b = CENTRE - 20 * n, CENTRE + 20 * n

    def in_rod(x):
        v = x - a
        h = v @ n
        r = np.linalg.norm(v - np.outer(h, n), axis=1)
        return (h >= 0) & (h <= 40) & (r <= 4.0) & (r >= 3.0)

    yield "rod", rod("r", a, b, 8.0, 1.0, bore_mm=6.0), in_rod

    Ts = transform_from(np.eye(3), [0.0, 0.0, -170.0])

    def in_shell(x):
        p = x - [0.0, 0.0, -170.0]
        r = np.hypot(p[:, 0], p[:, 2])
        return (np.abs(p[:, 1]) <= 160) & (p[:, 2] >= 0) & (r <= 165) & (r >= 145)

    yield "shell", half_cylinder_shell("a", Ts, 165.0, 20.0, 320.0, 1.0), in_shell


@pytest.mark.parametrize("name,body,inside", list(_cases()), ids=[c[0] for c in _cases()])
def test_chord_matches_sampled_inside_test(name, body, inside) -> None:
    spread = {"shell": 150.0, "sphere": 2.0, "rod": 6.0}.get(name, 12.0)
    dirs = _rays(CENTRE if name != "shell" else np.array([0.0, 0.0, -20.0]), spread, 12, seed=len(name))
    lo, hi = body.bounds_mm
    reach = np.linalg.norm(np.stack([lo, hi]) - SOURCE, axis=1)
    t0, t1 = reach.min() - np.linalg.norm(hi - lo), reach.max() + np.linalg.norm(hi - lo)
    expected = _sampled_chord(inside, dirs, t0, t1)
    np.testing.assert_allclose(body.chord(SOURCE, dirs), expected, atol=4 * STEP)
    assert expected.max() > 0  # the rays do cross the body


def test_bounds_contain_the_body() -> None:
    for name, body, inside in _cases():
        lo, hi = body.bounds_mm
        pts = np.random.default_rng(0).uniform(lo - 30, hi + 30, (20000, 3))
        outside_box = np.any((pts < lo - 1e-9) | (pts > hi + 1e-9), axis=1)
        assert not np.any(inside(pts) & outside_box), name


def test_float32_directions_agree() -> None:
    body = box("b", transform_from(_rot(1), CENTRE), (160.0, 160.0, 10.0), 1.0)
    dirs = _rays(CENTRE, 60.0, 500, seed=9)
    np.testing.assert_allclose(body.chord(SOURCE, dirs.astype(np.float32)), body.chord(SOURCE, dirs), atol=2e-3)
