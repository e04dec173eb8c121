"""Checkpoints are written atomically and a damaged one fails with an error that names it."""

from __future__ import annotations

import numpy as np
import pytest
from stable_baselines3.common import save_util
from toy_envs import ToySpeedEnv

from sb3_tad import TAD

TINY = dict(
    learning_starts=30,
    batch_size=4,
    seq_len=8,
    train_freq=8,
    imagination_horizon=4,
    imagination_batch=8,
    buffer_size=500,
    policy_kwargs=dict(deter_size=16, stoch_size=4, hidden_size=16),
)


@pytest.fixture(scope="module")
def model():
    m = TAD("MultiInputPolicy", ToySpeedEnv(), seed=0, **TINY)
    m.learn(60)
    return m


def _params(m):
    return {k: v.detach().clone() for k, v in m.policy.state_dict().items()}


def test_save_leaves_no_temporary_file(model, tmp_path):
    model.save(tmp_path / "ckpt")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ckpt.zip"]
    loaded = TAD.load(tmp_path / "ckpt")
    for k, v in _params(model).items():
        assert (loaded.policy.state_dict()[k] == v).all(), k


def test_crash_mid_save_keeps_the_last_checkpoint(model, tmp_path, monkeypatch):
    path = tmp_path / "ckpt.zip"
    model.save(path)
    good = path.read_bytes()

    real = save_util.save_to_zip_file

    def crash_halfway(save_path, *args, **kwargs):
        real(save_path, *args, **kwargs)
        with open(save_path, "r+b") as f:  # a torn write, then the process dies
            f.truncate(100)
        raise KeyboardInterrupt("killed mid-save")

    import stable_baselines3.common.base_class as base_class

    monkeypatch.setattr(base_class, "save_to_zip_file", crash_halfway)
    with pytest.raises(KeyboardInterrupt):
        model.save(path)
    assert path.read_bytes() == good
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ckpt.zip"]
    TAD.load(path)  # still loadable


@pytest.mark.parametrize("damage", ["truncate", "garbage"])
def test_corrupt_checkpoint_names_the_problem(model, tmp_path, damage):
    path = tmp_path / "ckpt.zip"
    model.save(path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2] if damage == "truncate" else np.random.default_rng(0).bytes(len(data)))
    with pytest.raises(ValueError, match="corrupt checkpoint"):
        TAD.load(path)


def test_missing_checkpoint(tmp_path):
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        TAD.load(tmp_path / "nothing.zip")
