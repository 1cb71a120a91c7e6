"""Fixtures that several test files share. Test data is always made here, never read from a
generated world on disk; the helpers beside this file (``sample_factory``, ``audit_pairs``,
``metrics_reference``) build it."""

from __future__ import annotations

import dataclasses
import shutil

import pytest
from sample_factory import write_store

from causalvad.world.config import world_preset


@pytest.fixture(scope="module")
def small_store(tmp_path_factory):
    """A hand-made store: 8 train and 4 val samples in 2 shards, speeds 3, 4, 5 m/s in turn."""
    return write_store(tmp_path_factory.mktemp("store"), {"train": 8, "val": 4}, num_shards=2, speed=lambda i: 3.0 + i % 3)


@pytest.fixture(scope="module")
def raster_world():
    """The smoke world's config with the raster sensor only (the closed loop's speed)."""
    return dataclasses.replace(world_preset("smoke"), sensors=("raster",))


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    """`reproduce --preset smoke` once per test file: (its folder, its REPORT.md)."""
    from causalvad.reproduce.pipeline import reproduce  # heavy: every room of the package

    out = tmp_path_factory.mktemp("reproduce")
    return out, reproduce("smoke", out, progress=False)


@pytest.fixture
def smoke_run_copy(smoke_run, tmp_path):
    """A test that reruns `reproduce` works on its own copy (mtimes kept), so tests pass in any order."""
    out, report = smoke_run
    mine = shutil.copytree(out, tmp_path / "reproduce", symlinks=True)
    return mine, mine / report.relative_to(out)


def pytest_collection_modifyitems(items):
    """Tests marked `first` go to the front: a pytest-xdist worker then starts on the longest file
    while the other takes the rest, instead of one long file ending the run alone."""
    items.sort(key=lambda item: item.get_closest_marker("first") is None)  # stable: the rest keep their order
