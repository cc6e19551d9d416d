"""The online API: TactileGenerator.predict / features against the model itself, preprocessing, refusals."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from feltcli.base.errors import CheckpointError, ConfigError, InputError
from feltcli.model.checkpoint import save_checkpoint
from feltcli.model.encoder import EncoderConfig, preprocess_images
from feltcli.model.generator import GeneratorConfig, build_model
from feltcli.model.inference import TactileGenerator, to_synced_frames

ENCODER = EncoderConfig.tiny()  # input 112: camera frames → 224 (sync) → 112 (encoder), as in train
GENERATOR = GeneratorConfig.tiny()


def _config(**data: object) -> dict[str, object]:
    config: dict[str, object] = {
        "encoder": ENCODER.to_dict(),
        "generator": GENERATOR.to_dict(),
        "train": {"freeze_encoder": False},
    }
    if data:
        config["data"] = dict(data)
    return config


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    torch.manual_seed(0)
    model = build_model(ENCODER, GENERATOR, freeze_encoder=False)
    with torch.no_grad():
        model.generator.heads.contact.bias.zero_()  # about half the cells in contact
    path = tmp_path_factory.mktemp("ck") / "best.pt"
    save_checkpoint(path, {"config": _config(), "model": model.state_dict()})
    return path


@pytest.fixture(scope="module")
def generator(checkpoint: Path) -> TactileGenerator:
    return TactileGenerator.from_checkpoint(checkpoint)


def camera_frames(n: int, height: int, width: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:height, 0:width]
    base = ((xx * 255) // width)[None, :, :, None] + rng.integers(0, 60, (n, height, width, 3))
    return (base + (yy[None, :, :, None] % 7)).clip(0, 255).astype(np.uint8)


def direct(generator: TactileGenerator, synced: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The model on synced frames through the encoder's preprocessing, with no API in between."""
    with torch.inference_mode():
        out = generator.model(preprocess_images(synced, generator.input_size))
    return out.pressure.numpy(), out.latent.numpy()


def test_predict_returns_the_models_tactile_image_for_one_frame_and_a_batch(
    generator: TactileGenerator,
) -> None:
    batch = camera_frames(3, 224, 224)
    pressure, _ = direct(generator, batch)
    one = generator.predict(batch[1])
    assert one.shape == (12, 64) and one.dtype == np.float32
    np.testing.assert_allclose(one, pressure[1], rtol=1e-5, atol=1e-6)
    many = generator.predict(batch)
    assert many.shape == (3, 12, 64)
    np.testing.assert_array_equal(many, pressure)
    assert (many >= 0).all() and many.std() > 1e-4  # a nonnegative image that varies over the cells
    np.testing.assert_array_equal(generator.predict(torch.from_numpy(batch)), many)  # torch input too


def test_features_are_the_per_pad_maps_or_their_mean(generator: TactileGenerator) -> None:
    batch = camera_frames(2, 224, 224, seed=1)
    _, latent = direct(generator, batch)
    maps = generator.features(batch)
    assert maps.shape == (2, 2, 12, 32, GENERATOR.readout_channels) and maps.dtype == np.float32
    np.testing.assert_array_equal(maps, latent)
    pooled = generator.features(batch[0], pool="mean")
    assert pooled.shape == (2 * GENERATOR.readout_channels,)
    np.testing.assert_allclose(
        pooled[: GENERATOR.readout_channels], latent[0, 0].mean(axis=(0, 1)), rtol=1e-5
    )
    np.testing.assert_allclose(
        pooled[GENERATOR.readout_channels :], latent[0, 1].mean(axis=(0, 1)), rtol=1e-5
    )


def test_camera_frames_are_centre_cropped_and_area_resized_like_sync(generator: TactileGenerator) -> None:
    frame = camera_frames(1, 300, 480, seed=2)[0]
    # sync's crop: a centred 300×300 square at an even x offset (480 − 300) / 2 = 90
    by_hand = cv2.resize(frame[:, 90:390], (224, 224), interpolation=cv2.INTER_AREA)
    np.testing.assert_array_equal(to_synced_frames(frame[None], 224)[0], by_hand)
    pressure, _ = direct(generator, by_hand[None])
    np.testing.assert_allclose(generator.predict(frame), pressure[0], rtol=1e-5, atol=1e-6)
    square = camera_frames(1, 224, 224, seed=3)
    assert to_synced_frames(square, 224) is square  # synced frames are not touched


def test_validity_mask_blanks_the_invalid_pixels_before_the_encoder(checkpoint: Path, tmp_path: Path) -> None:
    mask = np.ones((224, 224), dtype=bool)
    mask[:, :40] = False
    png = tmp_path / "mask.png"
    cv2.imwrite(str(png), mask.astype(np.uint8) * 255)
    state = torch.load(checkpoint, weights_only=True)
    state["config"]["train"]["validity_mask"] = str(
        png
    )  # what felt train records (TrainConfig.validity_mask)
    masked_ck = tmp_path / "masked.pt"
    save_checkpoint(masked_ck, state)
    gen = TactileGenerator.from_checkpoint(masked_ck)
    assert gen.validity_mask is not None and gen.validity_mask.sum() == mask.sum()
    frame = camera_frames(1, 224, 224, seed=4)
    with torch.inference_mode():
        expected = gen.model(preprocess_images(frame, gen.input_size, validity_mask=mask)).pressure.numpy()
    np.testing.assert_allclose(gen.predict(frame), expected, rtol=1e-5, atol=1e-6)
    blacked = frame.copy()
    blacked[:, :, :40] = 0
    np.testing.assert_allclose(gen.predict(frame), gen.predict(blacked), rtol=1e-5, atol=1e-6)
    png.unlink()
    with pytest.raises(InputError, match="validity mask"):
        TactileGenerator.from_checkpoint(masked_ck)


def test_frame_size_comes_from_the_training_data(checkpoint: Path, tmp_path: Path) -> None:
    state = torch.load(checkpoint, weights_only=True)
    state["config"]["data"] = {"frame_size": 160}
    path = tmp_path / "small_frames.pt"
    save_checkpoint(path, state)
    assert TactileGenerator.from_checkpoint(path).frame_size == 160


def test_bf16_autocast_is_close_to_fp32(checkpoint: Path, generator: TactileGenerator) -> None:
    batch = camera_frames(2, 224, 224, seed=5)
    bf16 = TactileGenerator.from_checkpoint(checkpoint, precision="bf16")
    got, expected = bf16.features(batch), generator.features(batch)
    assert not np.array_equal(got, expected)
    assert np.abs(got - expected).mean() < 0.03 * np.abs(expected).mean()


def test_compiled_forward_gives_the_eager_result(checkpoint: Path, generator: TactileGenerator) -> None:
    # the eager backend checks the compile wiring without inductor's minutes of C++ builds on CPU
    compiled = TactileGenerator.from_checkpoint(
        checkpoint, compile=True, compile_options={"backend": "eager"}
    )
    batch = camera_frames(2, 224, 224, seed=6)
    np.testing.assert_allclose(compiled.predict(batch), generator.predict(batch), rtol=1e-5, atol=1e-6)


def test_from_checkpoint_uses_the_ema_weights_by_default(checkpoint: Path, tmp_path: Path) -> None:
    state = torch.load(checkpoint, weights_only=True)
    ema = {f"module.{k}": v.clone() for k, v in state["model"].items()}
    ema["module.generator.heads.contact.bias"] += 20.0  # the EMA model predicts contact everywhere
    state.update(ema={**ema, "n_averaged": torch.tensor(5)}, ema_scope="model")
    path = tmp_path / "ema.pt"
    save_checkpoint(path, state)
    frame = camera_frames(1, 224, 224, seed=7)[0]
    with_ema = TactileGenerator.from_checkpoint(path).predict(frame)
    without = TactileGenerator.from_checkpoint(path, use_ema=False).predict(frame)
    # σ(ℓ + 20) ≈ 1 against σ(ℓ) < 1: the EMA model's image is the intensity itself, larger in every cell
    assert (with_ema >= without).all() and with_ema.mean() > 1.2 * without.mean()


@pytest.mark.parametrize(
    "bad",
    [
        np.zeros((224, 224, 3), np.float32),
        np.zeros((224, 224, 4), np.uint8),
        np.zeros((224, 224), np.uint8),
        np.zeros((0, 224, 224, 3), np.uint8),
    ],
    ids=["float", "rgba", "gray", "empty"],
)
def test_refuses_input_that_is_not_uint8_rgb(generator: TactileGenerator, bad: np.ndarray) -> None:
    with pytest.raises(InputError):
        generator.predict(bad)


def test_refuses_devices_and_precisions_it_cannot_run(checkpoint: Path) -> None:
    if not torch.cuda.is_available():
        with pytest.raises(ConfigError, match="CUDA is not available"):
            TactileGenerator.from_checkpoint(checkpoint, device="cuda")
    with pytest.raises(ConfigError, match="fp16"):
        TactileGenerator.from_checkpoint(checkpoint, precision="fp16")
    with pytest.raises(ConfigError, match="unknown precision"):
        TactileGenerator.from_checkpoint(checkpoint, precision="int8")
    with pytest.raises(ConfigError, match="CUDA graphs need a CUDA device"):
        TactileGenerator.from_checkpoint(checkpoint, cuda_graphs=True)


def test_devices_are_auto_cpu_cuda_or_mps() -> None:
    from feltcli.model.inference import resolve_device

    assert resolve_device("auto") == torch.device("cuda" if torch.cuda.is_available() else "cpu")
    assert resolve_device("cpu") == torch.device("cpu")
    with pytest.raises(ConfigError, match="unsupported device 'meta'"):
        resolve_device("meta")
    with pytest.raises(ConfigError, match="unknown device 'gpu'"):
        resolve_device("gpu")


def test_precisions_mean_one_autocast_each() -> None:
    from feltcli.model.inference import PRECISIONS, autocast_context, autocast_dtype

    assert PRECISIONS == ("fp32", "bf16", "fp16")
    assert [autocast_dtype(p) for p in PRECISIONS] == [None, torch.bfloat16, torch.float16]
    with autocast_context(torch.device("cpu"), "bf16"):
        assert torch.is_autocast_enabled("cpu") and torch.get_autocast_dtype("cpu") == torch.bfloat16
    with autocast_context(torch.device("cpu"), "fp32"):
        assert not torch.is_autocast_enabled("cpu")


def test_the_synced_frame_size_is_the_one_sync_writes() -> None:
    from feltcli.base.defaults import OUTPUT_SIZE
    from feltcli.model.inference import SYNCED_FRAME_SIZE

    assert SYNCED_FRAME_SIZE == OUTPUT_SIZE == 224


def test_unknown_outputs_are_refused_by_name(generator: TactileGenerator) -> None:
    with pytest.raises(ConfigError, match="unknown outputs: depth"):
        generator.infer(np.zeros((1, 224, 224, 3), np.uint8), ("pressure", "depth"))


def test_refuses_a_checkpoint_that_is_not_a_generator(tmp_path: Path) -> None:
    other = tmp_path / "resnet.pt"
    torch.save({"format": "something-else", "model": {}}, other)
    with pytest.raises(CheckpointError, match="not a feltcli generator checkpoint"):
        TactileGenerator.from_checkpoint(other)
    with pytest.raises(CheckpointError, match="does not exist"):
        TactileGenerator.from_checkpoint(tmp_path / "missing.pt")
