"""``tad_envs``: a Gymnasium suite of task distributions (shared dynamics, different rewards).

Importing the package registers every id; ``python -m tad_envs`` prints them with their
splits and task parameters. See :mod:`tad_envs.core` for the contract all ids share.
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

from tad_envs.core import SPLITS, Task, TaskDistribution, TaskDistributionEnv
from tad_envs.wrappers import ACTION_KEY, OBS_KEY, REWARD_KEY, RewardObservationWrapper, is_reward_informed

__all__ = [
    "ACTION_KEY",
    "ENV_IDS",
    "OBS_KEY",
    "REWARD_KEY",
    "SPLITS",
    "RewardObservationWrapper",
    "Task",
    "TaskDistribution",
    "TaskDistributionEnv",
    "is_reward_informed",
]

# id -> (entry point, default kwargs). Episode limits live in the envs (they depend on
# action_repeat), so no TimeLimit wrapper is registered.
# --- dm_control-based ids (tad_envs/dmc.py) -------------------------------------------
_DMC_IDS: dict[str, tuple[str, dict]] = {
}
# --- Gymnasium MuJoCo v5-based ids (tad_envs/mujoco.py) --------------------------------
_MUJOCO_IDS: dict[str, tuple[str, dict]] = {
}

ENV_IDS: tuple[str, ...] = tuple(_DMC_IDS) + tuple(_MUJOCO_IDS)

for _id, (_entry_point, _kwargs) in {**_DMC_IDS, **_MUJOCO_IDS}.items():
    if _id not in registry:
        register(id=_id, entry_point=_entry_point, kwargs=_kwargs, disable_env_checker=False)
