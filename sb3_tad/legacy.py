"""Checkpoints saved by earlier versions of TAD keep loading: their parameter and setting names are mapped here.

Two layouts changed since the first checkpoints:

* behaviour learning got its own module (:mod:`sb3_tad.behavior`): the actor, critics, return normaliser and their
  optimisers moved from the policy into ``policy.behavior`` (:meth:`LegacyCheckpointMixin.set_parameters`);
* settings were grouped: the flat arguments ``free_nats``, ``actor_lr``, ``task_loss_weight``, ... became
  ``world_model_kwargs`` / ``behavior_kwargs`` / ``task_loss_kwargs``, ``reward_target`` moved into
  ``policy_kwargs``, ``exploration_noise`` became SB3's ``action_noise``, and ``reward_input="none"`` became
  ``None`` (:func:`upgrade_attributes`, run on the attributes SB3's ``load`` restored).

Checkpoints now save every loss and behaviour setting resolved, so later changes of a default need nothing here.
Those saved before hold only the settings their user named: :data:`LEGACY_BEHAVIOR_DEFAULTS` and
:data:`LEGACY_WORLD_MODEL_DEFAULTS` fill the others with the defaults they trained with (the fixed entropy weight of
before the learned one; the balanced KL with 1 free nat), so that no later change of a default changes them.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.noise import NormalActionNoise

from sb3_tad.behavior import BehaviorConfig
from sb3_tad.world_model import WorldModelLossConfig

# old flat attribute -> (group attribute, key in the group)
LEGACY_SETTINGS: dict[str, tuple[str, str]] = {
    **{name: ("world_model_kwargs", name) for name in ("free_nats", "kl_balance", "kl_scale", "kl_form")},
    "task_loss_weight": ("task_loss_kwargs", "weight"),
    "sc_temperature": ("task_loss_kwargs", "sc_temperature"),
    "sc_positives": ("task_loss_kwargs", "sc_positives"),
    **{
        name: ("behavior_kwargs", name)
        for name in (
            "actor_lr", "critic_lr", "actor_entropy", "target_entropy", "entropy_lr", "lambda_",
            "imagination_horizon", "imagination_batch",
        )  # fmt: skip
    },
    "reward_target": ("policy_kwargs", "reward_target"),
}


def upgrade_attributes(attrs: dict[str, Any], action_dim: int) -> bool:
    """Map an old checkpoint's flat settings in ``attrs`` (a model's ``__dict__``) to the grouped ones, in place.

    The flat value wins over its group's entry: a flat setting only exists in a checkpoint saved before the groups,
    so an entry beside it is the constructor's default that ``load`` starts from. ``exploration_noise > 0`` becomes a
    :class:`NormalActionNoise` of that std where no ``action_noise`` was set.

    :return: whether anything was mapped
    """
    if not any(name in attrs for name in (*LEGACY_SETTINGS, "exploration_noise")):
        return False  # a current model (or checkpoint): "none" is then a bad value for the RSSM to refuse
    for old, (group, key) in LEGACY_SETTINGS.items():
        if old in attrs:
            value = attrs.pop(old)
            attrs[group] = {**(attrs.get(group) or {}), key: value}
    if attrs.get("reward_input") == "none":
        attrs["reward_input"] = None
    sigma = float(attrs.pop("exploration_noise", 0.0))
    if sigma > 0 and attrs.get("action_noise") is None:
        attrs["action_noise"] = NormalActionNoise(np.zeros(action_dim), sigma * np.ones(action_dim))
    return True


#: Behaviour defaults that changed after checkpoints began to save every setting: what a checkpoint saved before
#: then trained with (a fixed entropy weight) where its ``behavior_kwargs`` does not say.
LEGACY_BEHAVIOR_DEFAULTS: dict[str, Any] = {"actor_entropy": 3e-4, "entropy_lr": None}

#: World-model loss defaults that changed after checkpoints began to save every setting: the balanced KL with one
#: free nat at unit weight, what a checkpoint saved before trained with where its ``world_model_kwargs`` does not say.
LEGACY_WORLD_MODEL_DEFAULTS: dict[str, Any] = {"free_nats": 1.0, "kl_balance": 0.8, "kl_scale": 1.0, "kl_form": "balanced"}

# settings group -> (its config class, the defaults of then that fill what a partial saved dict does not name)
_LEGACY_GROUP_DEFAULTS: dict[str, tuple[type, dict[str, Any]]] = {
    "behavior_kwargs": (BehaviorConfig, LEGACY_BEHAVIOR_DEFAULTS),
    "world_model_kwargs": (WorldModelLossConfig, LEGACY_WORLD_MODEL_DEFAULTS),
}

# TADPolicy constructor arguments that became behavior_kwargs keys
_LEGACY_POLICY_ARGS = ("actor_lr", "critic_lr", "actor_entropy", "target_entropy", "entropy_lr")


def upgrade_policy_data(data: dict[str, Any]) -> dict[str, Any]:
    """A standalone ``TADPolicy.save`` file's constructor arguments with the flat behaviour settings grouped and
    ``reward_input="none"`` as None (for :meth:`sb3_tad.policies.TADPolicy.load`)."""
    data = dict(data)
    moved = {name: data.pop(name) for name in _LEGACY_POLICY_ARGS if name in data}
    if moved:
        data["behavior_kwargs"] = {**moved, **(data.get("behavior_kwargs") or {})}
        if data.get("reward_input") == "none":
            data["reward_input"] = None
    return data


class LegacyCheckpointMixin:
    """For :class:`sb3_tad.TAD`: loads the parameter and setting names of older checkpoints."""

    # Before sb3_tad.behavior, the policy held these parts directly.
    _LEGACY_POLICY_PREFIXES = ("actor.", "critic.", "critic_target.", "return_normalizer.")
    _LEGACY_OPTIMIZERS = {
        "policy.actor_optimizer": "policy.behavior.actor_optimizer",
        "policy.critic_optimizer": "policy.behavior.critic_optimizer",
        "entropy_coef_optimizer": "policy.behavior.entropy_optimizer",
    }

    def _upgrade_legacy_attributes(self) -> None:
        """Called first by ``_setup_model``: SB3's ``load`` has just restored the checkpoint's attributes."""
        upgrade_attributes(self.__dict__, int(np.prod(self.action_space.shape)))  # type: ignore[attr-defined]
        # Saved before TAD wrote the resolved reward timing into policy_kwargs: "arrival" was then every route's default.
        kwargs = self.__dict__.get("policy_kwargs") or {}
        if "reward_target" not in kwargs:
            self.policy_kwargs = {**kwargs, "reward_target": "arrival"}  # type: ignore[attr-defined]
        # Saved before TAD wrote every setting of a group (a partial dict): the defaults of then fill the gaps.
        for group, (config_class, defaults) in _LEGACY_GROUP_DEFAULTS.items():
            saved = self.__dict__.get(group) or {}
            if not isinstance(saved, config_class) and {f.name for f in dataclasses.fields(config_class)} - set(saved):
                setattr(self, group, {**defaults, **saved})

    def set_parameters(self, load_path_or_dict: Any, exact_match: bool = True, device: th.device | str = "auto") -> None:
        """SB3's ``set_parameters``; also accepts the parameter names of checkpoints from before ``policy.behavior``."""
        if isinstance(load_path_or_dict, dict) and "policy" in load_path_or_dict:
            params = dict(load_path_or_dict)
            params["policy"] = {
                (f"behavior.{k}" if k.startswith(self._LEGACY_POLICY_PREFIXES) else k): v for k, v in params["policy"].items()
            }
            legacy = False
            for old, new in self._LEGACY_OPTIMIZERS.items():
                if old in params:
                    params[new] = params.pop(old)
                    legacy = True
            coef = self.policy.behavior.log_entropy_coef  # type: ignore[attr-defined]
            if legacy and coef is not None and "behavior.log_entropy_coef" not in params["policy"]:
                # the old layout kept it outside the policy, in pytorch_variables, which SB3 loads next
                params["policy"]["behavior.log_entropy_coef"] = coef.detach().clone()
            load_path_or_dict = params
        super().set_parameters(load_path_or_dict, exact_match=exact_match, device=device)  # type: ignore[misc]
