"""Shared settings of the tests: the tiny TAD that learns and updates within a few hundred env steps."""

from __future__ import annotations

from typing import Any

#: TAD keyword arguments small enough for a test to learn, update, save and load in seconds.
TINY_TAD: dict[str, Any] = dict(
    learning_starts=60,
    batch_size=4,
    seq_len=8,
    train_freq=8,
    imagination_horizon=4,
    imagination_batch=16,
    buffer_size=2000,
    policy_kwargs=dict(deter_size=16, stoch_size=4, hidden_size=16, cnn_depth=4),
)
