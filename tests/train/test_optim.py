"""The optimiser and schedule: warm-up then cosine decay, weight decay on weights only."""

from __future__ import annotations

import pytest
import torch

from feltcli.train.optim import build_optimizer, lr_factor, parameter_groups


def test_lr_warms_up_linearly_then_decays_by_cosine() -> None:
    f = [lr_factor(s, warmup_steps=4, total_steps=12, min_ratio=0.0) for s in range(13)]
    assert f[:4] == pytest.approx([0.25, 0.5, 0.75, 1.0])
    assert f[4] == pytest.approx(1.0) and f[8] == pytest.approx(0.5) and f[12] == pytest.approx(0.0)
    assert all(a >= b for a, b in zip(f[4:], f[5:], strict=False))


def test_weight_decay_applies_to_linear_and_conv_weights_only() -> None:
    model = torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.LayerNorm(4), torch.nn.Conv2d(4, 2, 1))
    decay, no_decay = parameter_groups(model, 0.003)
    assert decay["weight_decay"] == 0.003 and no_decay["weight_decay"] == 0.0
    assert {tuple(p.shape) for p in decay["params"]} == {(4, 3), (2, 4, 1, 1)}
    assert len(no_decay["params"]) == 4  # two biases, LayerNorm weight and bias


def test_the_schedule_sets_the_lr_of_each_step_and_saves_no_function() -> None:
    model = torch.nn.Linear(2, 2)
    optimizer, scheduler = build_optimizer(
        model, lr=0.1, weight_decay=0.0, warmup_steps=2, total_steps=4, min_lr_ratio=0.0
    )
    seen = []
    for _ in range(4):
        seen.append(optimizer.param_groups[0]["lr"])
        optimizer.step()
        scheduler.step()
    assert seen == pytest.approx([0.05, 0.1, 0.1, 0.05])
    assert scheduler.state_dict()["lr_lambdas"] == [None, None]  # no copy of the lambda (per group)
