"""Fixtures shared by the test modules."""

from __future__ import annotations

import copy
from typing import Any

import pytest

from tests.presets import TINY_TAD
from tests.toy_envs import ToySpeedEnv


@pytest.fixture
def tiny_tad_kwargs() -> dict[str, Any]:
    """A fresh copy of :data:`tests.presets.TINY_TAD` (tests may edit it)."""
    return copy.deepcopy(TINY_TAD)


@pytest.fixture
def toy_env() -> ToySpeedEnv:
    """The toy speed distribution whose task shows only in the reward (:mod:`tests.toy_envs`)."""
    return ToySpeedEnv()
