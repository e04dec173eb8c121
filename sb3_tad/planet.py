"""PlaNet: the same world model as Dreamer, acting by planning in it with the cross-entropy method (CEM).

PlaNet (Hafner et al., 2019) learns the RSSM that Dreamer learns and has no actor or critic: at every env step it
filters the latent with the new observation, then searches action sequences in imagination and executes the first
action of the best plan. In the TAD paper it is the "reward-blind history policy" baseline (Pi2).

* **World model**: trained exactly as :class:`sb3_tad.Dreamer`'s (same loss, batches, schedule: ``PlaNet`` takes
  every :class:`sb3_tad.TAD` argument and passes it through). No reward input by default; ``reward_input="gru"``
  gives the reward-informed planner (the imagined rewards are fed back to the GRU as TAD's imagination does).
* **No behaviour learner**: the policy holds no actor, critic or their optimisers (nothing of them in checkpoints);
  ``imagination_*`` and the actor's / critic's arguments are accepted and unused.
* **CEM** (:func:`cem_plan`): a diagonal Gaussian over ``horizon`` x action, starting at N(0, 1); each of
  ``iterations`` rounds samples ``candidates`` sequences (clipped to [-1, 1]), scores all of them (and all envs) in
  one batched prior rollout (:meth:`sb3_tad.world_model.WorldModel.imagine`: the RSSM's ``img_step`` with sampled
  prior latents and the reward head, summed without discount over the horizon), and refits mean and std to the
  ``top_k`` best. The plan is the final mean; its first action is executed. PlaNet's defaults: horizon 12,
  10 iterations, 1000 candidates, top 100 (``planner_kwargs``). The horizon counts agent steps (the suite's DMC ids
  repeat each action twice, PlaNet repeated 2-8 times per domain).
* **Exploration**: Gaussian noise of std 0.3 added to the planned action while collecting (PlaNet's), through SB3's
  ``action_noise`` (a :class:`~stable_baselines3.common.noise.NormalActionNoise` by default; ``action_noise=None``
  turns it off). Warm-up steps (``learning_starts``) act at random and only filter the latent, they do not plan.
* **Randomness**: the planner draws from its own ``torch.Generator`` (seeded from ``seed``; see
  :meth:`PlanetPolicy.seed_planner`), never from torch's global stream. ``predict(..., deterministic=True)`` filters
  with the posterior mean and plans with a generator seeded afresh from that seed at every call, so the plan is a
  function of the observation and the state, not of the other envs planned beside it (evaluations are reproducible
  whatever their number of envs, and a loaded model plans what the saved one planned); ``deterministic=False`` (collection) samples the posterior and draws from the running generator.

Planning costs far more per env step than an actor (``benchmarks/planet_predict.py``; numbers in the README's
"CPU speed" section).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Mapping
from typing import Any, ClassVar, NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.noise import ActionNoise, NormalActionNoise
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv
from stable_baselines3.common.vec_env import VecEnv
from torch import nn

from sb3_tad.policies import TADPolicy
from sb3_tad.tad import Dreamer

#: PlaNet's exploration noise: std of the Gaussian added to the planned action while collecting ([-1, 1] units).
PLANET_NOISE_STD = 0.3


class PlannerSettings(NamedTuple):
    """CEM sizes (PlaNet's defaults)."""

    horizon: int = 12  # imagined agent steps per candidate plan
    iterations: int = 10  # refits of the Gaussian per env step
    candidates: int = 1000  # action sequences scored per iteration
    top_k: int = 100  # elites the Gaussian is refitted to


def planner_settings(planner_kwargs: Mapping[str, Any] | PlannerSettings | None = None) -> PlannerSettings:
    """Validated :class:`PlannerSettings` from ``planner_kwargs`` (missing keys take PlaNet's defaults).

    :raises ValueError: on an unknown key, a value that is not a positive int, or ``top_k > candidates``
    """
    if isinstance(planner_kwargs, PlannerSettings):
        planner_kwargs = planner_kwargs._asdict()
    given = dict(planner_kwargs or {})
    unknown = sorted(set(given) - set(PlannerSettings._fields))
    if unknown:
        raise ValueError(f"unknown planner_kwargs {unknown}: expected keys among {list(PlannerSettings._fields)}")
    for name, value in given.items():
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ValueError(f"planner_kwargs[{name!r}] must be a positive int, got {value!r}")
    settings = PlannerSettings(**{k: int(v) for k, v in given.items()})
    if settings.top_k > settings.candidates:
        raise ValueError(f"planner_kwargs: top_k ({settings.top_k}) must not exceed candidates ({settings.candidates})")
    return settings


@th.no_grad()
def cem_plan(
    world_model: Any,
    deter: th.Tensor,
    stoch: th.Tensor,
    start_reward: th.Tensor,
    action_dim: int,
    settings: PlannerSettings,
    generator: th.Generator | None = None,
) -> th.Tensor:
    """The first action of the CEM plan from each start state, ``(n, action_dim)`` in ``[-1, 1]``.

    Every iteration scores all ``n x candidates`` sequences in one prior rollout of ``world_model.imagine`` (its
    ``rewards[1:]``, the rewards of the imagined steps, summed over the horizon); elites are chosen per start state.
    The iteration's random draws (the candidates' noise, the prior samples) are the same for every start state, so
    each start state is planned as it would be alone: an evaluation's plans do not depend on how many envs it
    steps together.

    :param world_model: a :class:`sb3_tad.world_model.WorldModel` (anything with ``rssm.stoch_size`` and ``imagine``)
    :param deter: ``(n, deter_size)`` filtered start states
    :param stoch: ``(n, stoch_size)``
    :param start_reward: ``(n,)`` the reward of arriving at each start state (what ``imagine`` starts from)
    :param action_dim: action size
    :param settings: CEM sizes
    :param generator: the random stream of the candidates and of the prior samples (torch's global one when None)
    """
    n = deter.shape[0]
    horizon, n_cand, top_k = settings.horizon, settings.candidates, settings.top_k
    device = deter.device
    batch = n * n_cand
    start_deter = deter.repeat_interleave(n_cand, 0)
    start_stoch = stoch.repeat_interleave(n_cand, 0)
    start_rew = start_reward.float().reshape(n).repeat_interleave(n_cand, 0)
    stoch_size = int(world_model.rssm.stoch_size)
    zero_log_prob = deter.new_zeros(batch)
    mean = deter.new_zeros(n, 1, horizon, action_dim)
    std = deter.new_ones(n, 1, horizon, action_dim)
    for _ in range(settings.iterations):
        # One draw per iteration, shared by the start states: a row's plan does not depend on the rows beside it.
        eps = th.randn(1, n_cand, horizon, action_dim, device=device, generator=generator)
        candidates = (mean + std * eps).clamp_(-1.0, 1.0)  # (n, N, H, A)
        steps = iter(candidates.permute(2, 0, 1, 3).reshape(horizon, batch, action_dim).unbind(0))
        prior_noise = th.randn(horizon, 1, n_cand, stoch_size, device=device, generator=generator)
        prior_noise = prior_noise.expand(horizon, n, n_cand, stoch_size).reshape(horizon, batch, stoch_size)

        def act(feat: th.Tensor) -> tuple[th.Tensor, th.Tensor]:  # the k-th call returns the candidates' k-th actions
            return next(steps), zero_log_prob

        imagined = world_model.imagine(start_deter, start_stoch, start_rew, act, horizon, noise=prior_noise)
        returns = imagined.rewards[1:].sum(0).reshape(n, n_cand)
        elite_idx = returns.topk(top_k, dim=1).indices  # (n, K)
        elites = candidates.gather(1, elite_idx[:, :, None, None].expand(n, top_k, horizon, action_dim))
        mean = elites.mean(1, keepdim=True)
        std = elites.std(1, unbiased=False, keepdim=True)
    return mean[:, 0, 0]


class NoBehavior(nn.Module):
    """PlaNet has no behaviour learner: no parameters, no optimisers, an update that does nothing.

    It stands where :class:`sb3_tad.behavior.Behavior` stands in :class:`sb3_tad.policies.TADPolicy`, so TAD's
    training loop trains the world model alone and checkpoints hold no actor or critic.
    """

    log_entropy_coef = None

    def optimizers(self) -> dict[str, th.optim.Optimizer]:
        return {}

    def imagination_settings(self, *args: Any, **kwargs: Any) -> None:
        return None  # nothing is imagined

    def update(self, *args: Any, **kwargs: Any) -> dict[str, float]:
        return {}


class PlanetPolicy(TADPolicy):
    """:class:`sb3_tad.policies.TADPolicy`'s world model and recurrent ``predict``, acting by CEM (:func:`cem_plan`).

    Takes every :class:`~sb3_tad.policies.TADPolicy` argument (those of the actor and critic are unused) and

    :param planner_kwargs: CEM sizes, keys of :class:`PlannerSettings` (``horizon``, ``iterations``, ``candidates``,
        ``top_k``); PlaNet's defaults for missing keys
    """

    def __init__(self, *args: Any, planner_kwargs: Mapping[str, Any] | None = None, **kwargs: Any) -> None:
        self.planner = planner_settings(planner_kwargs)  # validated before anything is built
        super().__init__(*args, **kwargs)
        self.planner_seed = 0
        self._planning_on = True

    def _build(self, lr_schedule: Any) -> None:
        super()._build(lr_schedule)
        self.behavior = NoBehavior()  # replaces the actor / critic TADPolicy built: PlaNet never trains one

    _NO_ACTOR = "PlaNet has no actor: it acts by planning (PlanetPolicy.plan, sb3_tad.planet.cem_plan)"

    @property
    def actor(self) -> Any:
        raise AttributeError(self._NO_ACTOR)

    def __getattr__(self, name: str) -> Any:
        if name == "actor":  # nn.Module's __getattr__ would replace the property's message with a generic one
            raise AttributeError(self._NO_ACTOR)
        return super().__getattr__(name)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data["planner_kwargs"] = self.planner._asdict()
        return data

    # ------------------------------------------------------------------ randomness
    def seed_planner(self, seed: int) -> None:
        """Seed the planner's generator (the running stream of ``deterministic=False`` and the per-call seed of
        ``deterministic=True``)."""
        self.planner_seed = int(seed) % (2**63)
        self.__dict__.pop("_planner_generator", None)

    def _generator(self, device: th.device, deterministic: bool) -> th.Generator:
        if deterministic:
            return th.Generator(device=device).manual_seed(self.planner_seed)
        gen = self.__dict__.get("_planner_generator")
        if gen is None or gen.device != device:
            gen = th.Generator(device=device).manual_seed(self.planner_seed)
            self.__dict__["_planner_generator"] = gen
        return gen

    @contextlib.contextmanager
    def planning(self, enabled: bool) -> Iterator[None]:
        """Within the block, ``step`` / ``predict`` plan only if ``enabled`` (else they filter the latent and return a
        zero action: PlaNet's random warm-up steps need the latent, not a plan)."""
        saved, self._planning_on = self._planning_on, bool(enabled)
        try:
            yield
        finally:
            self._planning_on = saved

    # ------------------------------------------------------------------ acting
    def plan(
        self, deter: th.Tensor, stoch: th.Tensor, start_reward: th.Tensor, generator: th.Generator | None = None
    ) -> th.Tensor:
        """The first action, in ``[-1, 1]``, of the CEM plan from each filtered state (:func:`cem_plan`)."""
        return cem_plan(self.world_model, deter, stoch, start_reward, self.action_dim, self.planner, generator)

    def _filter_and_act(
        self,
        obs: dict[str, th.Tensor],
        deter: th.Tensor,
        stoch: th.Tensor,
        prev_action: th.Tensor,
        prev_reward: th.Tensor,
        reward_now: th.Tensor,
        deterministic: bool,
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """``h_t``, ``s_t`` (one ``RSSM.obs_step``, as TAD filters) and the planned action."""
        n = deter.shape[0]
        gen = self._generator(deter.device, deterministic)
        noise = None if deterministic else th.randn(n, self.stoch_size, device=deter.device, generator=gen)
        deter, stoch = self._filter_step(obs, deter, stoch, prev_action, prev_reward, reward_now, noise)
        if not self._planning_on:
            return deter, stoch, deter.new_zeros(n, self.action_dim)
        # the reward of arriving at the current row: what imagination starts from (the "gru" route reads it first)
        return deter, stoch, self.plan(deter, stoch, reward_now.reshape(n), gen)


class _PlanetNoise:
    """The default of ``PlaNet(action_noise=...)``: PlaNet's N(0, 0.3^2) per action dimension."""

    def __repr__(self) -> str:
        return f"NormalActionNoise(sigma={PLANET_NOISE_STD})"


_PLANET_DEFAULT_NOISE: Any = _PlanetNoise()


class PlaNet(Dreamer):
    """PlaNet: :class:`sb3_tad.Dreamer`'s world model, no actor or critic, acting by CEM planning in the model.

    Takes every :class:`sb3_tad.TAD` argument with Dreamer's defaults (``task_loss=None``, no reward input;
    ``reward_input="gru"`` gives the reward-informed planner), and

    :param planner_kwargs: CEM sizes (:class:`PlannerSettings`: ``horizon`` 12, ``iterations`` 10, ``candidates``
        1000, ``top_k`` 100 by default, PlaNet's); e.g. ``dict(candidates=300, iterations=5, top_k=30)`` on a CPU
    :param action_noise: SB3 action noise added to the planned action while collecting; by default PlaNet's
        Gaussian of std 0.3 (a ``NormalActionNoise``); ``None`` for none

    See :mod:`sb3_tad.planet` for the planner, its randomness and its cost.
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MultiInputPolicy": PlanetPolicy,
        "MlpPolicy": PlanetPolicy,
        "CnnPolicy": PlanetPolicy,
        "PlanetPolicy": PlanetPolicy,
    }
    policy: PlanetPolicy

    def __init__(
        self,
        policy: str | type[PlanetPolicy] = "MultiInputPolicy",
        env: GymEnv | str | None = None,
        planner_kwargs: Mapping[str, Any] | None = None,
        action_noise: ActionNoise | None = _PLANET_DEFAULT_NOISE,
        **kwargs: Any,
    ) -> None:
        self.planner_kwargs = planner_settings(planner_kwargs)._asdict()
        if "planner_kwargs" in (kwargs.get("policy_kwargs") or {}):
            raise ValueError("pass planner_kwargs to PlaNet itself, not inside policy_kwargs")
        default_noise = action_noise is _PLANET_DEFAULT_NOISE
        super().__init__(policy, env, action_noise=None if default_noise else action_noise, **kwargs)
        if default_noise and isinstance(getattr(self, "action_space", None), spaces.Box):
            dim = int(np.prod(self.action_space.shape))
            self.action_noise = NormalActionNoise(np.zeros(dim), PLANET_NOISE_STD * np.ones(dim))

    def _check_env(self, env: VecEnv) -> None:
        if not isinstance(self.action_space, spaces.Box):
            raise TypeError(
                f"{type(self).__name__} supports only continuous (Box) action spaces, got {self.action_space}: the "
                "cross-entropy method fits a Gaussian over action sequences"
            )
        super()._check_env(env)

    def _setup_model(self) -> None:
        # the planner's sizes travel to the policy (and into saved policy_kwargs) from PlaNet's own argument
        self.planner_kwargs = planner_settings(self.planner_kwargs)._asdict()
        self.policy_kwargs = {**self.policy_kwargs, "planner_kwargs": self.planner_kwargs}
        super()._setup_model()
        self._seed_planner()

    def _seed_planner(self) -> None:
        seed = self.seed if self.seed is not None else int(th.randint(0, 2**62, (1,)))
        self.policy.seed_planner(seed)

    def set_random_seed(self, seed: int | None = None) -> None:
        """SB3's ``set_random_seed``; also reseeds the planner's generator (:meth:`PlanetPolicy.seed_planner`)."""
        super().set_random_seed(seed)
        if seed is not None and isinstance(getattr(self, "policy", None), PlanetPolicy):
            self.policy.seed_planner(seed)

    def set_parameters(self, load_path_or_dict: Any, exact_match: bool = True, device: th.device | str = "auto") -> None:
        """SB3's ``set_parameters`` (TAD's renaming of pre-``policy.behavior`` checkpoints does not apply)."""
        BaseAlgorithm.set_parameters(self, load_path_or_dict, exact_match=exact_match, device=device)

    def _sample_action(
        self, learning_starts: int, action_noise: ActionNoise | None = None, n_envs: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        """TAD's collection step; warm-up steps (random actions) filter the latent without planning."""
        with self.policy.planning(self.num_timesteps >= learning_starts):
            return super()._sample_action(learning_starts, action_noise, n_envs)
