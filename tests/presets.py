"""Shared settings of the tests: the tiny TAD that learns and updates within a few hundred env steps."""

from __future__ import annotations

from typing import Any

#: TAD keyword arguments small enough for a test to learn, update, save and load in seconds.
TINY_TAD: dict[str, Any] = dict(
    learning_starts=60,
    batch_size=4,
    seq_len=8,
    train_freq=8,
    buffer_size=2000,
    behavior_kwargs=dict(imagination_horizon=4, imagination_batch=16),
    policy_kwargs=dict(deter_size=16, stoch_size=4, hidden_size=16, cnn_depth=4),
)

#: The settings that are dicts of settings: :func:`with_settings` merges them key by key.
GROUPS = ("world_model_kwargs", "task_loss_kwargs", "behavior_kwargs", "policy_kwargs", "replay_buffer_kwargs")


def with_settings(base: dict[str, Any], **overrides: Any) -> dict[str, Any]:
    """``base`` with ``overrides``; a group of :data:`GROUPS` is merged into ``base``'s, anything else replaced."""
    out = dict(base)
    for key, value in overrides.items():
        out[key] = {**(out.get(key) or {}), **value} if key in GROUPS and isinstance(value, dict) else value
    return out
