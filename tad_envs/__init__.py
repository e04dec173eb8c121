"""``tad_envs``: a Gymnasium suite of task distributions (shared dynamics, different rewards).

Importing the package registers every id; ``python -m tad_envs`` prints them with their
splits and task parameters. See :mod:`tad_envs.core` for the contract all ids share.
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

from tad_envs.core import SPLITS, Task, TaskDistribution, TaskDistributionEnv
from tad_envs.wrappers import ACTION_KEY, OBS_KEY, REWARD_KEY, RewardObservationWrapper, VecRewardObservation, is_reward_informed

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
    "VecRewardObservation",
    "is_reward_informed",
]

# id -> (entry point, default kwargs). Episode limits live in the envs (they depend on
# action_repeat), so no TimeLimit wrapper is registered.
# --- dm_control-based ids (tad_envs/dmc.py) -------------------------------------------
_DMC_IDS: dict[str, tuple[str, dict]] = {
    "TadCheetahSpeed-v0": ("tad_envs.dmc:CheetahSpeedEnv", {}),
    "TadCheetahSpeedB015-v0": ("tad_envs.dmc:CheetahSpeedEnv", {"width": 0.15}),
    "TadCheetahSpeedB01-v0": ("tad_envs.dmc:CheetahSpeedEnv", {"width": 0.1}),
    "TadCheetahSpeedSparse5-v0": ("tad_envs.dmc:CheetahSpeedEnv", {"reward_every": 5}),
    "TadCheetahSpeedSparse10-v0": ("tad_envs.dmc:CheetahSpeedEnv", {"reward_every": 10}),
    "TadPendulumAngle-v0": ("tad_envs.dmc:PendulumAngleEnv", {}),
    "TadWalkerSpeed-v0": ("tad_envs.dmc:WalkerSpeedEnv", {}),
    "TadCartpoleBalanceMix-v0": ("tad_envs.dmc:DMCMixEnv", {"members": ("cartpole_balance", "cartpole_balance_sparse")}),
    "TadWalkerMix-v0": ("tad_envs.dmc:DMCMixEnv", {"members": ("walker_stand", "walker_walk", "walker_prostrate", "walker_flip")}),
    "TadCheetahMix-v0": (
        "tad_envs.dmc:DMCMixEnv",
        {"members": ("cheetah_run", "cheetah_run_backward", "cheetah_flip", "cheetah_flip_backward")},
    ),
    "TadWalkerStandWalk-v0": ("tad_envs.dmc:DMCMixEnv", {"members": ("walker_stand", "walker_walk")}),
    "TadWalkerWalkProstrate-v0": ("tad_envs.dmc:DMCMixEnv", {"members": ("walker_walk", "walker_prostrate")}),
    "TadCheetahRunMass-v0": ("tad_envs.dmc:DMCMassEnv", {"member": "cheetah_run"}),
    "TadWalkerWalkMass-v0": ("tad_envs.dmc:DMCMassEnv", {"member": "walker_walk"}),
    "TadAcrobotCartpolePendulum-v0": (
        "tad_envs.dmc:DMCMixEnv",
        {
            "members": (
                "cartpole_balance",
                "cartpole_balance_sparse",
                "cartpole_swingup",
                "cartpole_swingup_sparse",
                "acrobot_swingup",
                "acrobot_swingup_sparse",
                "pendulum_swingup",
            )
        },
    ),
    "TadWalkerCheetahHopper-v0": (
        "tad_envs.dmc:DMCMixEnv",
        {"members": ("walker_prostrate", "walker_stand", "walker_walk", "cheetah_run", "hopper_stand", "hopper_hop")},
    ),
}
# --- Gymnasium MuJoCo v5-based ids (tad_envs/mujoco.py) --------------------------------
_MUJOCO_IDS: dict[str, tuple[str, dict]] = {
    "TadHalfCheetahFwdBack-v0": ("tad_envs.mujoco:HalfCheetahFwdBackEnv", {}),
    "TadHalfCheetahVel-v0": ("tad_envs.mujoco:HalfCheetahVelEnv", {}),
    "TadHumanoidDirec2D-v0": ("tad_envs.mujoco:HumanoidDirec2DEnv", {}),
}

ENV_IDS: tuple[str, ...] = tuple(_DMC_IDS) + tuple(_MUJOCO_IDS)

for _id, (_entry_point, _kwargs) in {**_DMC_IDS, **_MUJOCO_IDS}.items():
    if _id not in registry:
        register(id=_id, entry_point=_entry_point, kwargs=_kwargs, disable_env_checker=False)
