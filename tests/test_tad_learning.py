"""Learning checks on the test-only goal-direction distribution (the task is visible only through the reward).

``test_tad_beats_dreamer_zero_shot`` is the issue's learning test: TAD-CE, which reads the previous reward and
is trained to recognise the task, must beat Dreamer (no reward input, no task term) on the *test* goals, whose
magnitudes it never saw. Dreamer cannot tell the directions apart, so its best expected return is about 0.
It trains four models (TAD-CE on three seeds, Dreamer on one): 4-6 minutes of CPU, hence ``slow``.
"""

from __future__ import annotations

import numpy as np
import pytest
from stable_baselines3.common.evaluation import evaluate_policy
from tests.toy_envs import ToySpeedEnv

from sb3_tad import TAD, Dreamer
from tad_envs.wrappers import RewardObservationWrapper

# The class default's KL, named: under the authors' plain KL with 3 free nats nearly all of this small model's steps
# sit under the floor, where it trains neither side, and its imagination (which rolls the prior) does not find the
# task; DreamerV3's balanced form (1 free nat) trains the prior on every step (ladder R4,
# benchmarks/results/ladder/README.md).
TOY_KL = dict(kl_form="balanced", free_nats=1.0, kl_scale=1.0)

LEARN = dict(
    world_model_kwargs=TOY_KL,
    learning_starts=400,
    batch_size=16,
    seq_len=20,
    train_freq=2,
    behavior_kwargs=dict(imagination_horizon=10, imagination_batch=128),
    policy_kwargs=dict(deter_size=64, stoch_size=16, hidden_size=64),
)


def _zero_shot_return(model, split: str = "test", episodes_per_task: int = 2) -> float:
    """Mean return over every task of the split, each pinned in turn (the policy never reads task labels)."""
    returns = []
    env = RewardObservationWrapper(ToySpeedEnv(split=split))
    for task_id in range(env.unwrapped.task_distribution.n_test if split == "test" else env.unwrapped.task_distribution.n_train):
        env.reset(seed=task_id, options={"task_id": task_id})  # sticky pin: evaluate_policy's resets keep the task
        rewards, _ = evaluate_policy(model, env, n_eval_episodes=episodes_per_task, warn=False, return_episode_rewards=True)
        returns.extend(rewards)
    return float(np.mean(returns))


def _fixed_batch_losses(model, batch) -> dict[str, float]:
    """World-model and task losses of one fixed batch (same latent noise each time)."""
    import torch as th

    from sb3_tad.task_losses import task_term

    th.manual_seed(123)
    wm = model.policy.world_model
    with th.no_grad():
        out = wm.loss(batch.observations, batch.actions, batch.rewards, batch.is_first, batch.is_terminal)
        feat = wm.features(out.states.deter, out.states.stoch)
        t_loss, metrics = task_term("ce", wm.task_head(feat), batch.task_id)
    return {"reward": float(out.terms["reward"]), "recon": float(out.terms["recon"]), "task": float(t_loss),
            "accuracy": metrics["task_accuracy"]}


def test_world_model_losses_go_down():
    small = {**LEARN, "learning_starts": 100, "train_freq": 1, "seq_len": 10,
             "behavior_kwargs": dict(imagination_horizon=10, imagination_batch=32),
             "policy_kwargs": dict(deter_size=32, stoch_size=8, hidden_size=32)}
    model = TAD("MultiInputPolicy", ToySpeedEnv(), seed=0, **small)
    model.learn(104)
    batch = model.replay_buffer.sample(16, 10)
    first = _fixed_batch_losses(model, batch)
    # the default "posterior" route first learns to encode the reward against the KL term: ~800 steps here
    model.learn(1000, reset_num_timesteps=False)
    later = _fixed_batch_losses(model, batch)
    assert later["recon"] < 0.5 * first["recon"]
    assert later["task"] < first["task"] - 0.1
    assert later["accuracy"] > first["accuracy"] + 0.2  # the latent learns to tell the tasks apart


@pytest.mark.slow
def test_tad_beats_dreamer_zero_shot():
    """TAD-CE beats Dreamer on each of three seeds (one seed can be luck), by a margin that lies between the learners
    that cannot find the task and TAD-CE at this preset on every seed of ladder R4."""
    steps = 1500
    dreamer_test = _zero_shot_return(Dreamer("MultiInputPolicy", ToySpeedEnv(), seed=0, **LEARN).learn(steps))
    for seed in (0, 1, 2):
        tad = TAD("MultiInputPolicy", ToySpeedEnv(), task_loss="ce", seed=seed, **LEARN).learn(steps)
        tad_test = _zero_shot_return(tad)
        print(f"zero-shot test return after {steps} steps, seed {seed}: TAD-CE {tad_test:.2f}, Dreamer {dreamer_test:.2f}")
        # The best a reward-blind policy can expect is E[d] * v = 0 per step; a reward-informed one ~ |d| * (20 - 2).
        assert tad_test > dreamer_test + 2.5, f"seed {seed}"
