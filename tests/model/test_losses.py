"""The FELT loss terms against hand computations (supplement § Contact and Pressure Losses)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from feltcli.base.errors import ConfigError
from feltcli.model.losses import (
    LossConfig,
    background_loss,
    contact_labels,
    dilate_pads,
    felt_loss,
    focal_loss,
    intensity_weights,
    logit_regularizer,
    shape_loss,
    soft_dice_loss,
    weighted_huber_loss,
)

CELLS = 12 * 64
LN2 = math.log(2.0)


def sigmoid(x: float) -> float:
    return 1.0 / (1.0 + math.exp(-x))


def zeros(batch: int = 1) -> np.ndarray:
    return np.zeros((batch, 12, 64), dtype=np.float64)


def t(x: np.ndarray) -> torch.Tensor:
    return torch.tensor(x, dtype=torch.float32)


def marked(mask: np.ndarray) -> set[tuple[int, int]]:
    return {(int(r), int(c)) for r, c in np.argwhere(mask > 0)}


def test_contact_labels_threshold_is_strictly_above_eps():
    y = zeros()
    y[0, 0, :4] = [0.0, 0.01, 0.0100001, 0.5]
    labels = contact_labels(t(y)).numpy()
    assert labels[0, 0, :4].tolist() == [0.0, 0.0, 1.0, 1.0]
    assert labels.sum() == 2


def test_dilation_is_3x3_and_stops_at_the_pad_seam():
    mask = zeros()
    mask[0, 0, 31] = 1  # top-right corner of the left pad
    mask[0, 6, 40] = 1  # interior of the right pad
    dilated = dilate_pads(t(mask)).numpy()[0]
    expected = {(0, 30), (0, 31), (1, 30), (1, 31)}
    expected |= {(r, c) for r in (5, 6, 7) for c in (39, 40, 41)}
    assert marked(dilated) == expected
    assert dilated[0, 32] == 0 and dilated[1, 32] == 0  # nothing leaks into the right pad


def test_dilation_from_the_right_pad_edge_does_not_reach_the_left_pad():
    mask = zeros()
    mask[0, 11, 32] = 1  # bottom-left corner of the right pad
    dilated = dilate_pads(t(mask)).numpy()[0]
    assert marked(dilated) == {(10, 32), (10, 33), (11, 32), (11, 33)}


def test_focal_loss_matches_hand_computation():
    logits, y = zeros(), zeros()
    y[0, 2, 3] = 0.5  # contact, logit 0
    y[0, 4, 5] = 0.5  # contact, logit 2
    logits[0, 4, 5] = 2.0
    logits[0, 7, 50] = -3.0  # background, logit -3
    labels = contact_labels(t(y))
    p2, pm3 = sigmoid(2.0), sigmoid(-3.0)
    total = (
        0.75 * 0.25 * LN2  # contact, p_t = 0.5
        + 0.75 * (1 - p2) ** 2 * -math.log(p2)  # contact, p_t = sigmoid(2)
        + 0.25 * pm3**2 * -math.log(1 - pm3)  # background, p_t = 1 - sigmoid(-3), (1 - p_t) = sigmoid(-3)
        + (CELLS - 3) * 0.25 * 0.25 * LN2  # background, logit 0
    )
    got = focal_loss(t(logits), labels, alpha=0.75, gamma=2.0).item()
    assert got == pytest.approx(total / CELLS, rel=1e-5)


def test_soft_dice_is_per_frame_with_plus_one_smoothing_then_averaged():
    y = zeros(2)
    y[0, 0, :3] = 1.0  # frame 0: 3 contact cells
    # frame 1: no contact
    logits = zeros(2)  # p = 0.5 everywhere
    expected_0 = 1 - (2 * 0.5 * 3 + 1) / (0.5 * CELLS + 3 + 1)
    expected_1 = 1 - 1 / (0.5 * CELLS + 0 + 1)
    got = soft_dice_loss(t(logits), contact_labels(t(y))).item()
    assert got == pytest.approx((expected_0 + expected_1) / 2, rel=1e-6)


def test_logit_regularizer_is_mean_square():
    logits = zeros()
    logits[0, 0, 0], logits[0, 1, 1] = 3.0, -4.0
    assert logit_regularizer(t(logits)).item() == pytest.approx(25.0 / CELLS)


def test_intensity_weights_contact_band_background():
    y = zeros()
    y[0, 5, 10] = 0.3832  # weight 4 * 1^0.5 = 4
    y[0, 5, 50] = 0.3832 * 4  # weight 4 * 4^0.5 = 8
    weights = intensity_weights(t(y), contact_labels(t(y))).numpy()[0]
    assert weights[5, 10] == pytest.approx(4.0)
    assert weights[5, 50] == pytest.approx(8.0)
    for r, c in [(4, 9), (4, 10), (4, 11), (5, 9), (5, 11), (6, 9), (6, 10), (6, 11), (4, 49), (6, 51)]:
        assert weights[r, c] == 2.0
    assert weights[3, 10] == 0.25 and weights[5, 12] == 0.25 and weights[0, 0] == 0.25
    assert np.sum(weights == 2.0) == 16
    assert np.sum(weights == 0.25) == CELLS - 18


def test_weighted_huber_is_normalised_by_mean_weight_and_uses_both_branches():
    y, y_hat = zeros(), zeros()
    y[0, 5, 10] = 0.3832  # contact, weight 4: error 0.5 -> quadratic 0.125
    y_hat[0, 5, 10] = 0.8832
    y_hat[0, 5, 11] = 3.0  # band, weight 2: error 3 -> linear 3 - 0.5 = 2.5
    y_hat[0, 0, 0] = 0.2  # background, weight 0.25: error 0.2 -> 0.02
    weights = intensity_weights(t(y), contact_labels(t(y)))
    numerator = 4.0 * 0.125 + 2.0 * 2.5 + 0.25 * 0.02
    denominator = 4.0 + 8 * 2.0 + (CELLS - 9) * 0.25
    got = weighted_huber_loss(t(y_hat), t(y), weights, delta=1.0).item()
    assert got == pytest.approx(numerator / denominator, rel=1e-5)


def test_background_loss_is_mean_positive_intensity_outside_dilated_contact():
    y, y_hat = zeros(2), zeros(2)
    y[0, 5, 10] = 0.5  # frame 0: 9 cells are the dilated region
    y_hat[0, 5, 10] = 5.0  # inside: ignored
    y_hat[0, 4, 11] = 5.0  # inside (band): ignored
    y_hat[0, 0, 0] = 0.6
    y_hat[0, 0, 1] = -2.0  # negative intensity is clamped to 0
    y_hat[1, 11, 63] = 0.3  # frame 1 has no contact: all its cells are background
    dilated = dilate_pads(contact_labels(t(y)))
    expected = (0.6 + 0.3) / (2 * CELLS - 9)
    assert background_loss(t(y_hat), dilated).item() == pytest.approx(expected, rel=1e-6)


def test_background_loss_is_zero_when_every_cell_is_contact():
    y_hat = torch.full((1, 12, 64), 0.7, requires_grad=True)
    dilated = torch.ones(1, 12, 64)
    loss = background_loss(y_hat, dilated)
    assert loss.item() == 0.0
    loss.backward()
    assert torch.all(y_hat.grad == 0)


def test_shape_loss_is_l1_between_energy_normalised_frames_averaged():
    eps = 1e-6
    y, y_hat = zeros(2), zeros(2)
    y[0, 0, 0], y[0, 0, 1] = 1.0, 3.0
    y_hat[0, 0, 0] = 2.0
    # frame 0: prediction puts all energy in cell a, target 1/4 in a and 3/4 in b
    frame0 = abs(2.0 / (2.0 + eps) - 1.0 / (4.0 + eps)) + abs(0.0 - 3.0 / (4.0 + eps))
    # frame 1: identical maps up to scale -> only the eps terms differ
    y[1, 3, 40], y_hat[1, 3, 40] = 0.5, 1.5
    frame1 = abs(1.5 / (1.5 + eps) - 0.5 / (0.5 + eps))
    got = shape_loss(t(y_hat), t(y), eps=eps).item()
    assert got == pytest.approx((frame0 + frame1) / 2, rel=1e-6)


def test_felt_loss_without_contact_in_the_batch():
    y = zeros(2)
    logits = zeros(2)
    y_hat = np.full((2, 12, 64), 0.2)
    terms = felt_loss(t(logits), t(y_hat), t(y))
    focal = 0.25 * 0.25 * LN2  # every cell background, p_t = 0.5
    dice = 1 - 1 / (0.5 * CELLS + 1)
    contact = focal + 0.5 * dice
    intensity = 0.5 * 0.2**2  # all weights 0.25, cancelled by the mean-weight normalisation
    bg = 0.2  # every cell is background
    shape = (0.2 * CELLS) / (0.2 * CELLS + 1e-6)  # target map is all zero
    values = terms.as_floats()
    assert values["focal"] == pytest.approx(focal, rel=1e-5)
    assert values["dice"] == pytest.approx(dice, rel=1e-6)
    assert values["logit_reg"] == 0.0
    assert values["contact"] == pytest.approx(contact, rel=1e-5)
    assert values["intensity"] == pytest.approx(intensity, rel=1e-5)
    assert values["bg"] == pytest.approx(bg, rel=1e-6)
    assert values["shape"] == pytest.approx(shape, rel=1e-6)
    assert values["total"] == pytest.approx(contact + intensity + 0.05 * bg + 0.05 * shape, rel=1e-5)


def test_felt_loss_with_every_cell_in_contact():
    y = np.full((1, 12, 64), 0.3832)  # contact weight exactly 4 everywhere, no band, no background
    logits = np.full((1, 12, 64), 1.0)
    y_hat = np.full((1, 12, 64), 0.3832 + 0.1)
    terms = felt_loss(t(logits), t(y_hat), t(y)).as_floats()
    p = sigmoid(1.0)
    focal = 0.75 * (1 - p) ** 2 * -math.log(p)
    dice = 1 - (2 * p * CELLS + 1) / (p * CELLS + CELLS + 1)
    contact = focal + 0.5 * dice + 0.01 * 1.0
    intensity = 0.5 * 0.1**2
    a, b = 0.4832, 0.3832
    shape = CELLS * abs(a / (a * CELLS + 1e-6) - b / (b * CELLS + 1e-6))
    assert terms["contact"] == pytest.approx(contact, rel=1e-5)
    assert terms["intensity"] == pytest.approx(intensity, rel=1e-4)
    assert terms["bg"] == 0.0
    assert terms["shape"] == pytest.approx(shape, abs=1e-6)
    assert terms["total"] == pytest.approx(contact + intensity + 0.05 * shape, rel=1e-5)


def test_felt_loss_respects_config_weights():
    rng = np.random.default_rng(3)
    y = rng.random((2, 12, 64)) * (rng.random((2, 12, 64)) > 0.7)
    logits, y_hat = rng.normal(size=(2, 12, 64)), rng.random((2, 12, 64))
    base = felt_loss(t(logits), t(y_hat), t(y)).as_floats()
    config = LossConfig(dice_weight=0.0, logit_reg_weight=0.0, bg_weight=1.0, shape_weight=0.0)
    changed = felt_loss(t(logits), t(y_hat), t(y), config).as_floats()
    assert changed["contact"] == pytest.approx(base["focal"], rel=1e-6)
    assert changed["total"] == pytest.approx(base["focal"] + base["intensity"] + base["bg"], rel=1e-6)


def test_gradients_are_finite_for_extreme_inputs():
    rng = np.random.default_rng(0)
    y = rng.random((3, 12, 64)) * (rng.random((3, 12, 64)) > 0.8)
    y[2] = 0.0  # one frame without contact
    logits = torch.tensor(rng.normal(scale=30.0, size=(3, 12, 64)), dtype=torch.float32, requires_grad=True)
    y_hat = torch.zeros(3, 12, 64, requires_grad=True)  # all-zero prediction: shape loss at 0 / eps
    terms = felt_loss(logits, y_hat, t(y))
    terms.total.backward()
    assert torch.isfinite(terms.total)
    assert torch.isfinite(logits.grad).all() and logits.grad.abs().sum() > 0
    assert torch.isfinite(y_hat.grad).all() and y_hat.grad.abs().sum() > 0


def test_bfloat16_predictions_give_float32_terms_close_to_float32():
    rng = np.random.default_rng(1)
    y = t(rng.random((2, 12, 64)) * (rng.random((2, 12, 64)) > 0.7))
    logits, y_hat = t(rng.normal(size=(2, 12, 64))), t(rng.random((2, 12, 64)))
    full = felt_loss(logits, y_hat, y)
    half = felt_loss(logits.bfloat16(), y_hat.bfloat16(), y)
    assert half.total.dtype == torch.float32
    assert half.total.item() == pytest.approx(full.total.item(), rel=2e-2)


def test_wrong_shapes_are_rejected():
    good = torch.zeros(2, 12, 64)
    with pytest.raises(ValueError, match=r"\(B, 12, 64\)"):
        felt_loss(torch.zeros(2, 24, 32), good, good)
    with pytest.raises(ValueError, match="same batch size"):
        felt_loss(good, good, torch.zeros(3, 12, 64))


def test_loss_config_round_trips_and_rejects_unknown_keys():
    config = LossConfig(huber_delta=0.5)
    assert LossConfig.from_dict(config.to_dict()) == config
    with pytest.raises(ConfigError, match="huber_detla"):
        LossConfig.from_dict({"huber_detla": 0.5})
