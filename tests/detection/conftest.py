"""Fixtures of the detection tests: simulated target images with their ground truth."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def target_views():
    """A factory: ``target_views(scene, seed, **options)`` -> {view name: ``bench.snap.TargetView``},
    each targeting rendered once per session (target images only: twice as fast as a case)."""
    from planner3d.bench.snap import simulated_target_views

    made: dict = {}

    def make(scene: str, seed: int, **options):
        key = (scene, seed, tuple(sorted(options.items())))
        if key not in made:
            made[key] = simulated_target_views(scene, seed, **options)
        return made[key]

    return make
