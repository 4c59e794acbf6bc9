from __future__ import annotations

import numpy as np
import pytest

import harvestvs  # noqa: F401  (selects the GL backend before mujoco is imported)
from harvestvs.sim.config import SceneConfig
from harvestvs.sim.scene import Orchard, build_orchard


@pytest.fixture(scope="session")
def orchard() -> Orchard:
    return build_orchard(SceneConfig(seed=3, apples_per_tree=3))


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)
