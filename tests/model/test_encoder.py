"""The DINOv2 encoder: equivalence with transformers' Dinov2Model, Meta's pos-embed arithmetic,
weight loading in both published layouts, preprocessing and bf16 autocast."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file

if TYPE_CHECKING:
    import transformers

from feltcli.base.errors import CheckpointError, ConfigError, InputError
from feltcli.model.encoder import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    ConvEncoder,
    DinoV2Encoder,
    EncoderConfig,
    build_encoder,
    hf_to_meta_state_dict,
    load_encoder_weights,
    make_encoder,
    preprocess_images,
)

torch.set_num_threads(2)

# A small DINOv2 with the real pretrain grid (518 / 14 = 37), so 224 input interpolates 37 -> 16.
SMALL = {"embed_dim": 64, "depth": 4, "num_heads": 4, "feature_layers": (1, 2, 3)}


def small_config(**overrides) -> EncoderConfig:
    return EncoderConfig(**{**SMALL, **overrides})


@pytest.fixture(scope="module")
def hf_model() -> transformers.Dinov2Model:
    """A small random Dinov2Model; transformers (a dev dependency) is imported here, so collecting the
    suite does not import it and only the tests that compare with it need it."""
    transformers = pytest.importorskip("transformers", reason="transformers (a dev dependency) is needed")
    torch.manual_seed(0)
    config = transformers.Dinov2Config(
        hidden_size=64, num_hidden_layers=4, num_attention_heads=4, image_size=518, patch_size=14
    )
    model = transformers.Dinov2Model(config).eval()
    with torch.no_grad():  # make LayerScale, biases and norms non-trivial
        for p in model.parameters():
            p.add_(torch.randn_like(p) * 0.05)
    return model


@pytest.fixture(scope="module")
def images() -> torch.Tensor:
    torch.manual_seed(1)
    return torch.randn(2, 3, 224, 224)


def hf_encoder(hf_model, **overrides) -> DinoV2Encoder:
    state, unknown = hf_to_meta_state_dict(hf_model.state_dict())
    assert unknown == []
    encoder = DinoV2Encoder(small_config(**overrides)).eval()
    encoder.load_state_dict(state, strict=True)
    return encoder


def test_intermediate_layers_equal_transformers_hidden_states_at_224(hf_model, images):
    encoder = hf_encoder(hf_model, interpolate_offset=0.0)  # HF resizes the pos-embed to a size
    with torch.no_grad():
        hidden = hf_model(pixel_values=images, output_hidden_states=True).hidden_states
        normed = encoder.get_intermediate_layers(images, [1, 2, 3], norm=True)
        raw = encoder.get_intermediate_layers(images, [1, 2, 3], norm=False)
        features = encoder(images)
        expected = [hf_model.layernorm(hidden[i + 1])[:, 1:] for i in (1, 2, 3)]
    assert features.shape == (2, 256, 64)
    for got, want, block in zip(normed, expected, (1, 2, 3), strict=True):
        torch.testing.assert_close(got, want, atol=1e-5, rtol=1e-5, msg=f"block {block}")
    for got, block in zip(raw, (1, 2, 3), strict=True):
        torch.testing.assert_close(got, hidden[block + 1][:, 1:], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(features, torch.stack(expected).mean(0), atol=1e-5, rtol=1e-5)


def test_final_norm_switch_averages_raw_block_outputs(hf_model, images):
    encoder = hf_encoder(hf_model, interpolate_offset=0.0, final_norm_on_features=False)
    with torch.no_grad():
        hidden = hf_model(pixel_values=images, output_hidden_states=True).hidden_states
        expected = torch.stack([hidden[i + 1][:, 1:] for i in (1, 2, 3)]).mean(0)
        torch.testing.assert_close(encoder(images), expected, atol=1e-5, rtol=1e-5)


def test_at_the_pretrain_resolution_no_interpolation_happens(hf_model):
    encoder = hf_encoder(hf_model)  # Meta's offset: irrelevant when the grid already is 37x37
    x = torch.randn(1, 3, 518, 518)
    with torch.no_grad():
        expected = hf_model(pixel_values=x).last_hidden_state[:, 1:]
        torch.testing.assert_close(encoder.get_intermediate_layers(x, [3])[0], expected, atol=1e-5, rtol=1e-5)


def bicubic_resize_1d_matrix(n_in: int, n_out: int, scale: float) -> np.ndarray:
    """Keys' cubic convolution (A = -0.75, half-pixel centres, border clamp), as a (n_out, n_in) matrix.

    ``scale`` is input cells per output cell; torch uses 1 / scale_factor when one is given and
    n_in / n_out when a size is given.
    """

    def kernel(x: float) -> float:
        a, x = -0.75, abs(x)
        if x <= 1:
            return (a + 2) * x**3 - (a + 3) * x**2 + 1
        if x < 2:
            return a * x**3 - 5 * a * x**2 + 8 * a * x - 4 * a
        return 0.0

    matrix = np.zeros((n_out, n_in))
    for i in range(n_out):
        src = (i + 0.5) * scale - 0.5
        base = math.floor(src)
        for k in range(base - 1, base + 3):
            matrix[i, min(max(k, 0), n_in - 1)] += kernel(src - k)
    return matrix


@pytest.mark.parametrize(("offset", "scale"), [(0.1, 37 / 16.1), (0.0, 37 / 16)])
def test_pos_embed_interpolation_follows_the_published_arithmetic(offset, scale):
    encoder = DinoV2Encoder(small_config(interpolate_offset=offset))
    tokens = torch.zeros(1, 257, 64)
    with torch.no_grad():
        got = encoder.interpolate_pos_encoding(tokens, 224, 224)[0].numpy()
    pos = encoder.pos_embed.detach()[0].double().numpy()
    grid = pos[1:].reshape(37, 37, 64)
    resize = bicubic_resize_1d_matrix(37, 16, scale)
    expected = np.einsum("ij,kl,jlc->ikc", resize, resize, grid).reshape(256, 64)
    np.testing.assert_allclose(got[0], pos[0], rtol=0, atol=0)  # the CLS position is kept as it is
    np.testing.assert_allclose(got[1:], expected, atol=2e-6)


def test_meta_and_hf_interpolation_differ_measurably(hf_model, images):
    meta, hf = hf_encoder(hf_model, interpolate_offset=0.1), hf_encoder(hf_model, interpolate_offset=0.0)
    tokens = torch.zeros(1, 257, 64)
    with torch.no_grad():
        gap = (
            meta.interpolate_pos_encoding(tokens, 224, 224) - hf.interpolate_pos_encoding(tokens, 224, 224)
        ).abs()
    assert gap.max() > 1e-3  # the +0.1 is not a rounding detail


def write_meta_pth(encoder: DinoV2Encoder, path) -> None:
    torch.save({k: v.clone() for k, v in encoder.state_dict().items()}, path)


def test_meta_pth_and_hf_folder_load_to_identical_outputs(hf_model, images, tmp_path):
    hf_model.save_pretrained(tmp_path / "dinov2-small")
    source = hf_encoder(hf_model)
    write_meta_pth(source, tmp_path / "dinov2_small_pretrain.pth")

    from_folder = build_encoder(small_config(), tmp_path / "dinov2-small")
    from_pth = build_encoder(small_config(), tmp_path / "dinov2_small_pretrain.pth")
    with torch.no_grad():
        expected = source(images)
        torch.testing.assert_close(from_folder(images), expected, atol=0, rtol=0)
        torch.testing.assert_close(from_pth(images), expected, atol=0, rtol=0)
    for encoder in (from_folder, from_pth):
        assert not encoder.training
        assert not any(p.requires_grad for p in encoder.parameters())


def test_a_random_encoder_stays_trainable_and_trains(images):
    encoder = build_encoder(EncoderConfig.tiny())
    assert encoder.training and all(p.requires_grad for p in encoder.parameters())
    x = torch.randn(2, 3, 112, 112)
    out = encoder(x)
    assert out.shape == (2, 64, 128)
    out.square().mean().backward()
    assert encoder.blocks[0].attn.qkv.weight.grad.abs().sum() > 0
    assert encoder.pos_embed.grad.abs().sum() > 0
    assert encoder.blocks[3].mlp.fc2.weight.grad is not None


def test_meta_file_without_mask_token_loads(tmp_path, images):
    source = DinoV2Encoder(small_config()).eval()
    state = {k: v for k, v in source.state_dict().items() if k != "mask_token"}
    torch.save(state, tmp_path / "no_mask.pth")
    loaded = build_encoder(small_config(), tmp_path / "no_mask.pth")
    with torch.no_grad():
        torch.testing.assert_close(loaded(images[:1]), source(images[:1]), atol=0, rtol=0)


def test_hf_state_dict_in_a_single_safetensors_file_loads(hf_model, tmp_path, images):
    save_file({k: v.contiguous() for k, v in hf_model.state_dict().items()}, tmp_path / "dinov2.safetensors")
    loaded = build_encoder(small_config(), tmp_path / "dinov2.safetensors")
    with torch.no_grad():
        torch.testing.assert_close(loaded(images[:1]), hf_encoder(hf_model)(images[:1]), atol=0, rtol=0)


def test_saved_and_in_memory_hf_names_remap_to_the_same_meta_state(hf_model, tmp_path):
    # transformers 5 names the attention q_proj/k_proj/v_proj/o_proj in memory, while save_pretrained
    # (and facebook/dinov2-base) use attention.attention.query/key/value and attention.output.dense.
    hf_model.save_pretrained(tmp_path / "saved")
    saved = load_file(tmp_path / "saved" / "model.safetensors")
    assert "encoder.layer.2.attention.attention.query.weight" in saved
    from_file, unknown_file = hf_to_meta_state_dict(saved)
    from_memory, unknown_memory = hf_to_meta_state_dict(hf_model.state_dict())
    assert unknown_file == unknown_memory == []
    assert from_file.keys() == from_memory.keys()
    assert all(torch.equal(from_file[k], from_memory[k]) for k in from_file)
    qkv_weight, qkv_bias = from_file["blocks.2.attn.qkv.weight"], from_file["blocks.2.attn.qkv.bias"]
    torch.testing.assert_close(qkv_weight[:64], saved["encoder.layer.2.attention.attention.query.weight"])
    torch.testing.assert_close(qkv_weight[64:128], saved["encoder.layer.2.attention.attention.key.weight"])
    torch.testing.assert_close(qkv_bias[128:], saved["encoder.layer.2.attention.attention.value.bias"])
    torch.testing.assert_close(from_file["blocks.2.ls1.gamma"], saved["encoder.layer.2.layer_scale1.lambda1"])
    torch.testing.assert_close(from_file["pos_embed"], saved["embeddings.position_embeddings"])


def test_vitb14_has_meta_state_dict_names_and_shapes():
    with torch.device("meta"):  # shapes and names only: no 86M-parameter random init on the CPU
        encoder = DinoV2Encoder(EncoderConfig.dinov2_vitb14())
        features = encoder(torch.zeros(1, 3, 224, 224))
    assert features.shape == (1, 256, 768)
    state = encoder.state_dict()
    block = ["norm1", "attn.qkv", "attn.proj", "norm2", "mlp.fc1", "mlp.fc2"]
    expected = {"cls_token", "pos_embed", "mask_token", "patch_embed.proj.weight", "patch_embed.proj.bias"}
    expected |= {"norm.weight", "norm.bias"}
    for i in range(12):
        expected |= {f"blocks.{i}.{m}.{p}" for m in block for p in ("weight", "bias")}
        expected |= {f"blocks.{i}.ls1.gamma", f"blocks.{i}.ls2.gamma"}
    assert set(state) == expected
    assert state["pos_embed"].shape == (1, 37 * 37 + 1, 768)
    assert state["mask_token"].shape == (1, 768)
    assert state["patch_embed.proj.weight"].shape == (768, 3, 14, 14)
    assert state["blocks.11.attn.qkv.weight"].shape == (3 * 768, 768)
    assert state["blocks.0.mlp.fc1.weight"].shape == (3072, 768)
    assert sum(v.numel() for v in state.values()) == 86_580_480


def test_random_init_follows_dinov2():
    encoder = DinoV2Encoder(small_config())
    assert torch.all(encoder.blocks[0].ls1.gamma == 1e-5) and torch.all(encoder.blocks[3].ls2.gamma == 1e-5)
    assert torch.all(encoder.mask_token == 0)
    assert encoder.cls_token.abs().max() < 1e-4
    assert 0.015 < encoder.pos_embed.std() < 0.025  # timm trunc_normal_(std=0.02): cut at +-2, i.e. ~none
    assert torch.all(encoder.blocks[1].mlp.fc1.bias == 0)


def test_wrong_shapes_raise_checkpoint_error_naming_file_and_keys(tmp_path):
    path = tmp_path / "wide.pth"
    write_meta_pth(DinoV2Encoder(small_config(embed_dim=96, num_heads=4)), path)
    target = DinoV2Encoder(small_config())
    before = target.pos_embed.detach().clone()
    with pytest.raises(CheckpointError) as info:
        load_encoder_weights(target, path)
    message = str(info.value)
    assert str(path) in message and "shape mismatch" in message and "cls_token (1, 1, 96)" in message
    assert torch.equal(target.pos_embed.detach(), before)  # nothing was loaded


def test_missing_and_unexpected_keys_are_named(tmp_path):
    state = DinoV2Encoder(small_config()).state_dict()
    del state["blocks.3.mlp.fc2.bias"]
    state["head.weight"] = torch.zeros(3)
    torch.save(state, tmp_path / "odd.pth")
    with pytest.raises(
        CheckpointError, match=r"missing key\(s\), first: blocks\.3\.mlp\.fc2\.bias.*head\.weight"
    ):
        load_encoder_weights(DinoV2Encoder(small_config()), tmp_path / "odd.pth")


def test_not_a_weights_file_raises_checkpoint_error(tmp_path):
    junk = tmp_path / "dinov2_vitb14_pretrain.pth"
    junk.write_text("this is not a checkpoint")
    with pytest.raises(CheckpointError, match="not a readable torch weights file") as info:
        build_encoder(small_config(), junk)
    assert str(junk) in str(info.value)
    torch.save({"cls_token": np.zeros(3)}, tmp_path / "pickled_numpy.pth")  # refused by weights_only loading
    with pytest.raises(CheckpointError, match="UnpicklingError: Unsupported global") as info:
        build_encoder(small_config(), tmp_path / "pickled_numpy.pth")
    assert "\n" not in str(info.value)  # the CLI prints it as one line
    torch.save([1, 2, 3], tmp_path / "list.pth")
    with pytest.raises(CheckpointError, match="not a state dict"):
        build_encoder(small_config(), tmp_path / "list.pth")
    with pytest.raises(CheckpointError, match="does not exist"):
        build_encoder(small_config(), tmp_path / "absent.pth")


def test_hf_folder_with_another_architecture_is_refused(hf_model, tmp_path):
    folder = tmp_path / "dinov2-small"
    hf_model.save_pretrained(folder)
    with pytest.raises(CheckpointError, match=r"num_hidden_layers=4 \(expected 6\)") as info:
        build_encoder(small_config(depth=6), folder)
    assert "config.json" in str(info.value)
    (folder / "model.safetensors").unlink()
    with pytest.raises(CheckpointError, match="model.safetensors is missing"):
        build_encoder(small_config(), folder)
    (folder / "config.json").write_text(json.dumps({"model_type": "vit"}))
    with pytest.raises(CheckpointError, match="expected 'dinov2'"):
        build_encoder(small_config(), folder)


def test_classifier_weights_in_a_dinov2_file_are_refused(hf_model, tmp_path):
    state = {f"dinov2.{k}": v.contiguous() for k, v in hf_model.state_dict().items()}
    state["classifier.weight"] = torch.zeros(10, 128)
    save_file(state, tmp_path / "classifier.safetensors")
    with pytest.raises(CheckpointError, match="not part of a DINOv2 backbone, first: classifier.weight"):
        build_encoder(small_config(), tmp_path / "classifier.safetensors")


def test_require_weights_without_weights_says_where_to_get_them():
    with pytest.raises(CheckpointError, match=r"dinov2_vitb14_pretrain\.pth.*facebook/dinov2-base"):
        build_encoder(EncoderConfig.dinov2_vitb14(), None, require_weights=True)


def test_bf16_autocast_forward_is_close_to_fp32(hf_model, images):
    encoder = hf_encoder(hf_model)
    with torch.no_grad():
        full = encoder(images)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            half = encoder(images)
    assert half.dtype in (torch.bfloat16, torch.float32)
    half = half.float()
    assert (half - full).abs().max() > 1e-4  # bf16 matmuls really ran
    cosine = torch.nn.functional.cosine_similarity(half.flatten(1), full.flatten(1)).min()
    assert cosine > 0.999
    assert (half - full).abs().mean() < 0.02 * full.abs().mean()


def test_preprocess_converts_normalises_and_orders_channels():
    frame = np.zeros((28, 28, 3), dtype=np.uint8)
    frame[..., 0], frame[..., 1], frame[..., 2] = 255, 0, 51
    out = preprocess_images(frame, 28)
    assert out.shape == (1, 3, 28, 28) and out.dtype == torch.float32
    for channel, value in enumerate((1.0, 0.0, 0.2)):
        want = (value - IMAGENET_MEAN[channel]) / IMAGENET_STD[channel]
        torch.testing.assert_close(out[0, channel], torch.full((28, 28), want), atol=1e-6, rtol=0)


def test_preprocess_resizes_a_batch_with_antialiasing():
    frames = np.zeros((3, 60, 60, 3), dtype=np.uint8)
    frames[:, :, ::2] = 255  # one-pixel stripes; plain bilinear at 3x lands on single columns: 0 or 1
    out = preprocess_images(torch.from_numpy(frames), 20)
    assert out.shape == (3, 3, 20, 20)
    gray = out[:, 0] * IMAGENET_STD[0] + IMAGENET_MEAN[0]
    # the antialiasing triangle filter (support 3 px each side) averages 5 columns: 4/9 or 5/9
    assert set(np.round(gray[:, :, 1:-1].double().numpy().ravel(), 3).tolist()) == {0.444, 0.556}


def test_preprocess_validity_mask_blackens_invalid_pixels_before_resizing():
    frame = np.full((56, 56, 3), 200, dtype=np.uint8)
    mask = np.ones((56, 56), dtype=bool)
    mask[:, :28] = False  # the left half is outside the fisheye circle
    out = preprocess_images(frame, 28, validity_mask=mask)
    black = (0.0 - IMAGENET_MEAN[1]) / IMAGENET_STD[1]
    lit = (200 / 255 - IMAGENET_MEAN[1]) / IMAGENET_STD[1]
    torch.testing.assert_close(out[0, 1, :, :13], torch.full((28, 13), black), atol=1e-5, rtol=0)
    torch.testing.assert_close(out[0, 1, :, 15:], torch.full((28, 13), lit), atol=1e-5, rtol=0)


def test_preprocess_rejects_bad_input():
    with pytest.raises(InputError, match="uint8"):
        preprocess_images(np.zeros((8, 8, 3), dtype=np.float32), 8)
    with pytest.raises(InputError, match=r"\(H, W, 3\)"):
        preprocess_images(np.zeros((8, 8, 4), dtype=np.uint8), 8)
    with pytest.raises(InputError, match="validity mask shape"):
        preprocess_images(np.zeros((8, 8, 3), dtype=np.uint8), 8, validity_mask=np.ones((4, 4), dtype=bool))


def test_configs_presets_round_trip_and_validate():
    tiny = EncoderConfig.tiny()
    assert (tiny.img_size, tiny.patch_size, tiny.num_patches, tiny.embed_dim, tiny.depth) == (
        112,
        14,
        64,
        128,
        4,
    )
    assert tiny.feature_layers == (1, 2, 3)
    base = EncoderConfig.dinov2_vitb14()
    assert base.num_patches == 256 and base.feature_layers == (3, 7, 11) and base.pretrain_grid == 37
    assert EncoderConfig.from_dict(json.loads(json.dumps(tiny.to_dict()))) == tiny
    with pytest.raises(ConfigError, match="feature_layers"):
        EncoderConfig(depth=4, feature_layers=(3, 7))
    with pytest.raises(ConfigError, match="multiple of patch_size"):
        EncoderConfig(img_size=100)
    with pytest.raises(ConfigError, match="unknown encoder setting"):
        EncoderConfig.from_dict({"depht": 3})


def test_get_intermediate_layers_returns_block_order_and_rejects_bad_indices():
    encoder = DinoV2Encoder(EncoderConfig.tiny()).eval()
    x = torch.randn(1, 3, 112, 112)
    with torch.no_grad():
        first, last = encoder.get_intermediate_layers(x, [3, 0])
        (only_last,) = encoder.get_intermediate_layers(x, [3])
    assert first.shape == last.shape == (1, 64, 128)
    torch.testing.assert_close(last, only_last, atol=0, rtol=0)
    with pytest.raises(ValueError, match="block indices"):
        encoder.get_intermediate_layers(x, [4])


# ---------------------------------------------------------------------------------- the conv encoder
SMALL_CONV = EncoderConfig(
    architecture="conv", img_size=32, patch_size=4, embed_dim=8, conv_widths=(4, 8), conv_stem=2
)


def test_tiny_conv_config_gives_8x8_tokens_of_width_128_and_round_trips():
    c = EncoderConfig.tiny_conv()
    assert (c.architecture, c.img_size, c.patch_size, c.conv_stem) == ("conv", 128, 16, 4)
    assert c.conv_widths == (32, 64, 128)
    assert (c.grid_size, c.num_patches, c.embed_dim) == (8, 64, 128)
    assert EncoderConfig.from_dict(json.loads(json.dumps(c.to_dict()))) == c
    assert EncoderConfig().architecture == "vit" and EncoderConfig.from_dict({}) == EncoderConfig()


def test_conv_config_refuses_widths_that_do_not_give_its_tokens():
    with pytest.raises(ConfigError, match="conv_widths"):
        EncoderConfig(architecture="conv", img_size=64, patch_size=8, embed_dim=32)
    with pytest.raises(ConfigError, match="conv_stem >= 1"):
        EncoderConfig(
            architecture="conv", img_size=64, patch_size=8, embed_dim=32, conv_widths=(32,), conv_stem=0
        )
    with pytest.raises(ConfigError, match="last conv width"):
        EncoderConfig(architecture="conv", img_size=64, patch_size=16, embed_dim=64, conv_widths=(8, 16, 32))
    with pytest.raises(ConfigError, match=r"total stride 16 of the conv encoder \(conv_stem 4 x 2 \*\* 2\)"):
        EncoderConfig(architecture="conv", img_size=64, patch_size=8, embed_dim=32, conv_widths=(8, 16, 32))
    with pytest.raises(ConfigError, match="architecture 'cnn'"):
        EncoderConfig(architecture="cnn")


def test_conv_encoder_gives_one_normalised_token_per_stride_cell_and_trains():
    torch.manual_seed(0)
    config = SMALL_CONV
    encoder = build_encoder(config)
    assert isinstance(encoder, ConvEncoder) and isinstance(make_encoder(config), ConvEncoder)
    names = [name for name, _ in encoder.named_parameters()][:2]
    assert names == ["stages.0.down.weight", "stages.0.down.bias"]
    stem, down = encoder.stages[0].down, encoder.stages[1].down
    assert stem.kernel_size == stem.stride == (2, 2)  # the patchify stem
    assert down.kernel_size == (3, 3) and down.stride == (2, 2)
    images = torch.randn(3, 3, 32, 32)
    tokens = encoder(images)
    assert tokens.shape == (3, 64, 8)  # (32 / 4)² cells, row-major, width 8
    torch.testing.assert_close(tokens.mean(-1), torch.zeros(3, 64), atol=1e-5, rtol=0)  # LayerNorm
    feature_map = encoder.stages(images)  # (3, 8, 8, 8): token 9 is row 1, column 1
    torch.testing.assert_close(
        tokens[:, 9],
        torch.nn.functional.layer_norm(feature_map[:, :, 1, 1], (8,), eps=1e-6),
        atol=1e-5,
        rtol=0,
    )
    assert all(p.requires_grad for p in encoder.parameters())  # no weights: it trains from scratch
    tokens.square().mean().backward()
    assert encoder.stages[0].down.weight.grad.abs().sum() > 0


def test_conv_encoder_has_no_pretrained_weights():
    config = SMALL_CONV
    with pytest.raises(CheckpointError, match="trained from scratch"):
        build_encoder(config, Path("dinov2_vitb14_pretrain.pth"))


def test_a_shard_index_naming_a_file_outside_the_model_folder_is_refused(hf_model, tmp_path):
    folder = tmp_path / "dinov2-small"
    hf_model.save_pretrained(folder)
    (folder / "model.safetensors").rename(tmp_path / "elsewhere.safetensors")
    index = {"weight_map": {"embeddings.cls_token": "../elsewhere.safetensors"}}
    (folder / "model.safetensors.index.json").write_text(json.dumps(index))
    refusal = (
        "model.safetensors.index.json weight_map leads outside the model folder: '../elsewhere.safetensors'"
    )
    with pytest.raises(InputError) as info:
        build_encoder(small_config(), folder)
    assert info.value.problem == refusal and info.value.path == str(folder)
