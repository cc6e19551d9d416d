"""Image augmentation of training frames: identity at zero, the paper's noise σ, rotation, colour."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from feltcli.train.image_augment import ImageAugmentConfig, augment_images

torch.set_num_threads(1)

OFF = ImageAugmentConfig(
    brightness=0, contrast=0, saturation=0, hue=0, noise_std=0, gamma_prob=0, gamma_max=1, rotation_deg=0
)


def test_augmentation_with_zero_magnitudes_is_the_identity() -> None:
    images = torch.rand(3, 3, 16, 16, generator=torch.Generator().manual_seed(0))
    out = augment_images(images, OFF, torch.Generator().manual_seed(1))
    torch.testing.assert_close(out, images)


def test_gaussian_noise_has_the_papers_sigma() -> None:
    images = torch.full((4, 3, 64, 64), 0.5)
    config = dataclasses.replace(OFF, noise_std=0.03)
    out = augment_images(images, config, torch.Generator().manual_seed(0))
    assert float((out - 0.5).std()) == pytest.approx(0.03, rel=0.05)


def test_rotation_turns_the_image_about_its_centre() -> None:
    images = torch.ones(32, 3, 32, 32)
    config = dataclasses.replace(OFF, rotation_deg=20.0)
    out = augment_images(images, config, torch.Generator().manual_seed(0))
    assert float(out[:, :, 15:17, 15:17].min()) == pytest.approx(1.0)  # the centre stays
    corners = out[:, 0, 0, 0]
    assert float(corners.mean()) < 0.5 and float(corners.max()) <= 1.0  # corners turn out: black fill
    black_pixels = (out[:, 0] < 1e-6).sum(dim=(1, 2))
    assert len(set(black_pixels.tolist())) > 8  # one angle per image


def test_colour_jitter_stays_in_range_and_changes_colour() -> None:
    images = torch.rand(8, 3, 8, 8, generator=torch.Generator().manual_seed(0))
    config = dataclasses.replace(
        OFF, brightness=0.4, contrast=0.4, saturation=0.4, hue=0.1, gamma_prob=1.0, gamma_max=1.5
    )
    out = augment_images(images, config, torch.Generator().manual_seed(0))
    assert float(out.min()) >= 0 and float(out.max()) <= 1
    assert float((out - images).abs().mean()) > 0.02


def test_augmenting_a_rank_slice_equals_the_slice_of_the_augmented_batch() -> None:
    images = torch.rand(8, 3, 28, 28, generator=torch.Generator().manual_seed(0))
    config = ImageAugmentConfig(gamma_prob=0.5)
    whole = augment_images(images, config, torch.Generator().manual_seed(11))
    for lo, hi in ((0, 4), (4, 8), (2, 4)):
        part = augment_images(
            images[lo:hi], config, torch.Generator().manual_seed(11), offset=lo, global_size=8
        )
        torch.testing.assert_close(part, whole[lo:hi], atol=1e-6, rtol=0)
    with pytest.raises(ValueError, match="not inside a batch of 8"):
        augment_images(images[2:4], config, torch.Generator(), offset=7, global_size=8)


def test_unknown_augment_settings_are_refused_by_name() -> None:
    from feltcli.base.errors import ConfigError

    with pytest.raises(ConfigError, match="unknown augment settings: blur"):
        ImageAugmentConfig.from_dict({"blur": 1.0})
    assert ImageAugmentConfig.from_dict({"noise_std": 0.1}).noise_std == 0.1
