"""The demo says what its table is: a smoke run, not a result."""

from __future__ import annotations

import inspect

import pytest
import torch

from sb3_tad import TAD
from sb3_tad.experiments import demo


def test_demo_learning_starts_is_tads_default():
    assert demo.LEARNING_STARTS == inspect.signature(TAD.__init__).parameters["learning_starts"].default


def test_demo_output_says_it_is_a_smoke_run_not_a_result(tmp_path, capsys):
    torch.set_num_threads(2)
    demo.main(["--env-id", "TadPendulumAngle-v0", "--steps", "40", "--learning-starts", "20", "--out", str(tmp_path), "--no-shipped"])
    out = capsys.readouterr().out
    assert "the first 20 with random actions" in out
    assert "| **test** | **all 2 tasks** |" in out  # the per-task table
    note = out.split("| **test** | **all 2 tasks** |")[1]
    assert "40-step smoke run" in note and "it is not a result" in note and "results/README.md" in note
    assert (tmp_path / "tad_TadPendulumAngle-v0_s0.zip").is_file()
    assert torch.get_num_threads() == 1  # the demo's default


@pytest.fixture(autouse=True)
def _restore_threads():
    before = torch.get_num_threads()
    yield
    torch.set_num_threads(before)
