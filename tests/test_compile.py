"""The ``torch.compile`` switch (policy kwarg ``compile``, ``SB3_TAD_COMPILE``): same losses as eager, a loud eager
fallback when compiling fails."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch as th

from benchmarks.seeded_update import compare, seeded_updates
from sb3_tad import world_model as wm_module
from sb3_tad.world_model import COMPILE_ENV, compile_setting

SMALL = dict(steps=450, updates=3, learning_starts=400)
LOSSES = ("train/world_model_loss", "train/recon_loss", "train/reward_loss", "train/kl_loss", "train/task_loss",
          "train/actor_loss", "train/critic_loss", "train/imagined_return", "train/actor_entropy")  # fmt: skip


def test_compile_setting_reads_the_env_over_the_kwarg(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(COMPILE_ENV, raising=False)
    assert compile_setting(False) is False and compile_setting(True) is True
    monkeypatch.setenv(COMPILE_ENV, "0")
    assert compile_setting(True) is False
    monkeypatch.setenv(COMPILE_ENV, "1")
    assert compile_setting(False) is True
    monkeypatch.setenv(COMPILE_ENV, "maybe")
    with pytest.raises(ValueError, match=COMPILE_ENV):
        compile_setting(False)


def test_failed_compile_warns_and_falls_back_to_the_same_numbers(monkeypatch: pytest.MonkeyPatch) -> None:
    """A compiler that fails: a warning naming the reason, compiling off, and the eager path's exact losses."""
    monkeypatch.delenv(COMPILE_ENV, raising=False)

    def broken_compile(fn, **kwargs):  # type: ignore[no-untyped-def]
        def run(*args):  # type: ignore[no-untyped-def]
            raise RuntimeError("no C++ compiler in this test")

        return run

    eager = seeded_updates(**SMALL)
    monkeypatch.setattr(wm_module.th, "compile", broken_compile)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fallback = seeded_updates(**SMALL, compile="updates")
    messages = [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]
    assert any("no C++ compiler in this test" in m and "filter" in m for m in messages), messages
    for region in ("imagine", "loss terms", "returns", "critic loss"):
        assert any("no C++ compiler in this test" in m and region in m for m in messages), (region, messages)
    # the first failing update ran the loop without host reads (a reset by the 0/1 mask at every row): the same
    # values, but autograd sums the gradients of a state in another order, so later updates differ by rounding
    for key in LOSSES:
        np.testing.assert_allclose(fallback[key], eager[key], rtol=1e-5, atol=1e-7, err_msg=key)


def test_one_failing_region_leaves_the_others_compiled(monkeypatch: pytest.MonkeyPatch) -> None:
    """A region whose compile fails runs eagerly from then on; the other regions keep their compiled functions."""
    monkeypatch.delenv(COMPILE_ENV, raising=False)
    built: list[str] = []

    def selective_compile(fn, **kwargs):  # type: ignore[no-untyped-def]
        name = getattr(fn, "__name__", "")
        built.append(name)
        if name != "_critic_loss":
            return fn  # an identity "compiler": the eager function itself

        def run(*args):  # type: ignore[no-untyped-def]
            raise RuntimeError("this region does not compile")

        return run

    monkeypatch.setattr(wm_module.th, "compile", selective_compile)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        seeded_updates(**SMALL, compile="updates")
    messages = [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]
    assert len(messages) == 1 and "critic loss" in messages[0] and "this region does not compile" in messages[0], messages
    assert built.count("_critic_loss") == 1, built  # built once, never retried
    assert {"_filter", "_loss_terms", "rollout", "_returns"} <= set(built), built


def test_policy_kwarg_reaches_the_world_model(monkeypatch: pytest.MonkeyPatch) -> None:
    from sb3_tad import TAD

    monkeypatch.delenv(COMPILE_ENV, raising=False)
    kwargs = dict(deter_size=8, stoch_size=4, hidden_size=8)
    default = TAD("MultiInputPolicy", "TadHalfCheetahFwdBack-v0", policy_kwargs=kwargs)
    # off by default: the first update of a process compiles for minutes, repaid only by long runs
    assert not default.policy.world_model.use_compile and default.policy._get_constructor_parameters()["compile"] is False
    no = TAD("MultiInputPolicy", "TadHalfCheetahFwdBack-v0", policy_kwargs={**kwargs, "compile": False})
    assert not no.policy.world_model.use_compile and not no.policy.world_model.rssm.use_compile
    on = TAD("MultiInputPolicy", "TadHalfCheetahFwdBack-v0", policy_kwargs={**kwargs, "compile": True})
    assert on.policy.world_model.use_compile and on.policy.world_model.rssm.use_compile
    monkeypatch.setenv(COMPILE_ENV, "0")
    off = TAD("MultiInputPolicy", "TadHalfCheetahFwdBack-v0", policy_kwargs={**kwargs, "compile": True})
    assert not off.policy.world_model.use_compile and not off.policy.world_model.rssm.use_compile


@pytest.mark.slow
def test_compiled_losses_match_eager(monkeypatch: pytest.MonkeyPatch) -> None:
    """Seeded updates through torch.compile give the eager losses up to float rounding (compiles for ~1-3 minutes)."""
    monkeypatch.delenv(COMPILE_ENV, raising=False)
    eager = seeded_updates(**SMALL)
    compiled = seeded_updates(**SMALL, compile="updates")
    diffs = compare(eager, compiled)
    worst = {key: diffs[key] for key in LOSSES}
    assert max(worst.values()) < 1e-4, worst
    assert th.get_num_threads() == 1
