"""Shared fixtures: small simulated datasets, made once per test session."""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("RERUN_ANALYTICS", "false")


@pytest.fixture(scope="session")
def tabletop_small(tmp_path_factory):
    """A small tabletop dataset without video: (dataset dir, list of package dirs)."""
    from core.sim.tabletop import simulate_dataset

    out = tmp_path_factory.mktemp("tabletop_small")
    return out, simulate_dataset(out, seed=3, video=False, small=True)


@pytest.fixture(scope="session")
def tabletop_small_video(tmp_path_factory):
    """A small tabletop dataset with rendered video."""
    from core.sim.tabletop import simulate_dataset

    out = tmp_path_factory.mktemp("tabletop_small_video")
    return out, simulate_dataset(out, seed=4, video=True, small=True)


@pytest.fixture(scope="session")
def workcell_small(tmp_path_factory):
    """A small workcell dataset without video: (dataset dir, list of package dirs)."""
    from core.sim.workcell import simulate_dataset

    out = tmp_path_factory.mktemp("workcell_small")
    return out, simulate_dataset(out, seed=3, video=False, small=True)


@pytest.fixture(scope="session")
def workcell_small_video(tmp_path_factory):
    from core.sim.workcell import simulate_dataset

    out = tmp_path_factory.mktemp("workcell_small_video")
    return out, simulate_dataset(out, seed=4, video=True, small=True)
