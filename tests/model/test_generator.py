"""The generator's structure and behaviour: shapes, heads, ablations, exchange gates, pad seam."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch
from torch import nn

from feltcli.base.errors import ConfigError
from feltcli.model.encoder import DinoV2Encoder, EncoderConfig
from feltcli.model.generator import (
    ABLATIONS,
    Attention,
    ConvReadout,
    DenseQueryInit,
    FeltModel,
    GeneratorConfig,
    PanelExchange,
    PointwiseReadout,
    TactileDecoder,
    TactileQueries,
    build_model,
    pads_to_image,
    predicted_pressure,
)

torch.set_num_threads(1)

SMALL = GeneratorConfig(
    token_dim=24, d_model=32, num_heads=2, num_layers=2, readout_channels=8, conv_blocks=2
)


def small(ablation: str = "none", **changes: object) -> TactileDecoder:
    torch.manual_seed(0)
    return TactileDecoder(dataclasses.replace(SMALL, ablation=ablation, **changes))


def tokens(batch: int = 3, n: int = 10, dim: int = 24, seed: int = 1) -> torch.Tensor:
    return torch.randn(batch, n, dim, generator=torch.Generator().manual_seed(seed))


def test_paper_defaults_are_the_supplement_table() -> None:
    c = GeneratorConfig()
    assert (c.token_dim, c.d_model, c.num_heads, c.num_layers) == (768, 768, 8, 2)
    assert (c.panel_rows, c.panel_cols, c.readout_channels, c.conv_blocks) == (12, 32, 256, 3)
    assert c.ablation == "none" and 0 < c.exchange_gate_init <= 1e-3


@pytest.mark.parametrize("ablation", ABLATIONS)
def test_every_ablation_predicts_the_stored_tactile_layout(ablation: str) -> None:
    out = small(ablation)(tokens())
    assert out.contact_logits.shape == out.intensity.shape == out.pressure.shape == (3, 12, 64)
    assert out.latent is not None and out.latent.shape == (3, 2, 12, 32, 8)
    assert bool((out.intensity > 0).all())  # softplus: nonnegative, never exactly zero
    assert torch.isfinite(out.contact_logits).all()


def test_pressure_is_the_contact_probability_times_the_conditional_intensity() -> None:
    logits = torch.tensor([[-2.0, 0.0, 3.0]])
    intensity = torch.tensor([[0.5, 0.6, 0.8]])
    expected = [0.5 / (1 + math.exp(2.0)), 0.3, 0.8 / (1 + math.exp(-3.0))]
    assert predicted_pressure(logits, intensity).tolist()[0] == pytest.approx(expected, rel=1e-6)
    out = small()(tokens())
    assert torch.allclose(out.pressure, torch.sigmoid(out.contact_logits) * out.intensity)


def test_gated_readout_is_the_intensity_where_contact_probability_reaches_one_half() -> None:
    logits = torch.tensor([[-2.0, -1e-4, 0.0, 3.0]])
    intensity = torch.tensor([[0.5, 0.6, 0.7, 0.8]])
    assert predicted_pressure(logits, intensity, "gated").tolist() == [
        [0.0, 0.0, pytest.approx(0.7), pytest.approx(0.8)]
    ]
    out = small(pressure_readout="gated")(tokens())
    expected = torch.where(torch.sigmoid(out.contact_logits) >= 0.5, out.intensity, 0.0)
    assert torch.equal(out.pressure, expected)
    with pytest.raises(ConfigError, match="pressure_readout"):
        GeneratorConfig(pressure_readout="median")


def test_contact_head_starts_at_the_focal_prior() -> None:
    out = small()(tokens())
    assert float(torch.sigmoid(out.contact_logits.detach()).mean()) == pytest.approx(0.01, abs=0.01)


def test_pads_to_image_puts_left_in_columns_0_to_31() -> None:
    pads = torch.stack([torch.zeros(1, 12, 32), torch.ones(1, 12, 32)], dim=1)
    image = pads_to_image(pads)
    assert image.shape == (1, 12, 64)
    assert float(image[:, :, :32].sum()) == 0 and float(image[:, :, 32:].min()) == 1


def test_queries_add_factorised_row_and_column_embeddings() -> None:
    torch.manual_seed(0)
    q = TactileQueries(3, 4, 5)
    out = q(2)
    assert out.shape == (2, 12, 5)
    cell = out[0].reshape(3, 4, 5) - q.queries.reshape(3, 4, 5)
    expected = q.row_embed[:, None, :] + q.col_embed[None, :, :]
    torch.testing.assert_close(cell, expected)


def test_full_model_has_one_gated_exchange_per_layer_with_gates_near_zero() -> None:
    g = small()
    assert g.exchanges is not None and len(g.exchanges) == SMALL.num_layers
    assert len(g.branches) == 2 and isinstance(g.readout, ConvReadout)
    for ex in g.exchanges:
        assert torch.all(ex.gate_left == 1e-3) and torch.all(ex.gate_right == 1e-3)


def test_exchange_attention_receives_gradient_from_the_first_step() -> None:
    g = small()
    out = g(tokens())
    (out.contact_logits.sum() + out.intensity.sum()).backward()
    assert g.exchanges is not None
    grad = g.exchanges[0].left_from_right.q.weight.grad
    assert grad is not None and float(grad.abs().sum()) > 0


def test_exchange_with_zero_gates_leaves_branches_independent() -> None:
    torch.manual_seed(0)
    ex = PanelExchange(8, 2, gate_init=0.0)
    left, right = torch.randn(2, 5, 8), torch.randn(2, 5, 8)
    new_left, new_right = ex(left, right)
    assert torch.equal(new_left, left) and torch.equal(new_right, right)
    ex = PanelExchange(8, 2, gate_init=0.5)
    new_left, _ = ex(left, right)
    changed_left, _ = ex(left, right + torch.randn(2, 5, 8))
    assert not torch.allclose(new_left, changed_left)  # left now reads right


def _left_output_after_changing_right_branch(ablation: str) -> float:
    g = small(ablation)
    x = tokens()
    before = g(x).contact_logits[:, :, :32].detach().clone()
    with torch.no_grad():
        g.branches[1].queries.queries.add_(torch.randn(g.branches[1].queries.queries.shape))
    after = g(x).contact_logits[:, :, :32]
    return float((after.detach() - before).abs().max())


def test_without_panel_exchange_the_left_pad_ignores_the_right_branch() -> None:
    assert _left_output_after_changing_right_branch("no-panel-exchange") == 0.0
    assert _left_output_after_changing_right_branch("none") > 0.0


def test_no_panel_exchange_keeps_dual_branches_and_conv_readout() -> None:
    g = small("no-panel-exchange")
    assert g.exchanges is None and len(g.branches) == 2 and isinstance(g.readout, ConvReadout)
    assert not any(isinstance(m, PanelExchange) for m in g.modules())


def test_single_decoder_is_one_24x32_decoder_without_exchange_conv_or_side_embedding() -> None:
    g = small("single-decoder")
    assert len(g.branches) == 1
    assert g.branches[0].queries.queries.shape == (24 * 32, SMALL.d_model)
    assert g.exchanges is None and isinstance(g.readout, PointwiseReadout)
    assert not any(isinstance(m, nn.Conv2d) for m in g.modules())
    assert not any("side_embed" in name for name, _ in g.named_parameters())


def test_single_decoder_rows_0_to_11_are_the_left_pad() -> None:
    g = small("single-decoder")
    decoded = g.decode(tokens())
    full = g.branches[0]
    assert decoded.shape == (3, 2, 384, SMALL.d_model)
    # Recompute the single stack and check the split: first 12 rows (384 cells) → left pad.
    x = full.queries(3)
    memory = g.token_proj(tokens())
    for layer in full.layers:
        x = layer(x, memory)
    x = full.norm(x)
    torch.testing.assert_close(decoded[:, 0], x[:, :384])
    torch.testing.assert_close(decoded[:, 1], x[:, 384:])


def test_no_conv_head_keeps_exchange_and_uses_pointwise_heads() -> None:
    g = small("no-conv-head")
    assert g.exchanges is not None and len(g.branches) == 2
    assert isinstance(g.readout, PointwiseReadout)
    assert not any(isinstance(m, nn.Conv2d) for m in g.modules())


def test_conv_readout_never_mixes_the_two_pads() -> None:
    torch.manual_seed(0)
    readout = ConvReadout(dim=6, channels=4, n_blocks=3, kernel=3, rows=12, cols=32)
    pads = torch.randn(2, 2, 384, 6)
    base = readout(pads)
    changed = pads.clone()
    changed[:, 1] += 5.0
    out = readout(changed)
    assert torch.equal(out[:, 0], base[:, 0])
    assert not torch.allclose(out[:, 1], base[:, 1])


def test_side_embedding_tells_identical_pads_apart() -> None:
    torch.manual_seed(0)
    readout = ConvReadout(dim=6, channels=4, n_blocks=1, kernel=3, rows=12, cols=32)
    same = torch.randn(1, 1, 384, 6).expand(1, 2, 384, 6)
    latent = readout(same)
    assert not torch.allclose(latent[:, 0], latent[:, 1])


def test_rejects_unknown_ablation_and_bad_sizes() -> None:
    with pytest.raises(ConfigError, match="unknown ablation"):
        GeneratorConfig(ablation="no-queries")
    with pytest.raises(ConfigError, match="divisible"):
        GeneratorConfig(d_model=30, num_heads=4)
    with pytest.raises(ConfigError, match="unknown generator settings"):
        GeneratorConfig.from_dict({"d_model": 32, "depth": 3})


def test_config_round_trips_through_a_dict() -> None:
    c = dataclasses.replace(SMALL, ablation="no-conv-head")
    assert GeneratorConfig.from_dict(c.to_dict()) == c


def _tiny_encoder_config() -> EncoderConfig:
    return EncoderConfig(
        img_size=28, patch_size=14, embed_dim=24, depth=1, num_heads=2, pretrain_grid=2, feature_layers=(0,)
    )


def test_frozen_encoder_gets_no_gradient_and_stays_in_eval_mode() -> None:
    model = build_model(_tiny_encoder_config(), SMALL, freeze_encoder=True)
    model.train()
    assert not model.encoder.training and model.generator.training
    images = torch.randn(2, 3, 28, 28)
    out = model(images)
    (out.intensity.sum() + out.contact_logits.sum()).backward()
    assert all(p.grad is None for p in model.encoder.parameters())
    assert any(p.grad is not None for p in model.generator.parameters())
    assert model.input_size == 28


def test_trainable_encoder_gets_gradient() -> None:
    model = build_model(_tiny_encoder_config(), SMALL, freeze_encoder=False)
    out = model(torch.randn(2, 3, 28, 28))
    out.intensity.sum().backward()
    assert model.encoder.patch_embed.proj.weight.grad is not None


def test_forward_equals_generator_on_the_encoder_tokens() -> None:
    model = build_model(_tiny_encoder_config(), SMALL, freeze_encoder=True).eval()
    images = torch.randn(2, 3, 28, 28)
    with torch.no_grad():
        direct = model(images)
        via_tokens = model.forward_tokens(model.encoder(images))
    torch.testing.assert_close(direct.intensity, via_tokens.intensity)
    torch.testing.assert_close(direct.contact_logits, via_tokens.contact_logits)


def test_model_refuses_an_encoder_of_another_width() -> None:
    with pytest.raises(ConfigError, match="token_dim"):
        FeltModel(
            DinoV2Encoder(_tiny_encoder_config()), TactileDecoder(dataclasses.replace(SMALL, token_dim=16))
        )


def test_bf16_autocast_forward_is_close_to_fp32() -> None:
    g = small().eval()
    x = tokens()
    with torch.no_grad():
        ref = g(x)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            low = g(x)
    assert low.intensity.dtype in (torch.bfloat16, torch.float32)
    torch.testing.assert_close(low.intensity.float(), ref.intensity, atol=0.02, rtol=0.05)


def test_paper_config_has_no_position_bias_and_tiny_has_one_per_cross_attention() -> None:
    narrow = dataclasses.replace(GeneratorConfig.paper(), d_model=32, token_dim=32, num_heads=2)
    paper = TactileDecoder(narrow)
    assert not any("position_bias" in name for name, _ in paper.named_parameters())
    tiny = TactileDecoder(GeneratorConfig.tiny())
    biases = {name: p for name, p in tiny.named_parameters() if "position_bias" in name}
    assert sorted(biases) == [f"branches.{b}.layers.0.cross_attn.position_bias" for b in (0, 1)]
    assert all(p.shape == (2, 384, 64) and not p.any() for p in biases.values())  # 2 heads x cells x tokens
    single = TactileDecoder(dataclasses.replace(GeneratorConfig.tiny(), ablation="single-decoder"))
    assert single.branches[0].layers[0].cross_attn.position_bias.shape == (2, 768, 64)


def test_position_bias_starting_at_zero_leaves_the_output_unchanged_and_learns() -> None:
    plain = small(num_tokens=10)
    biased = small(num_tokens=10, position_bias=True)
    missing, unexpected = biased.load_state_dict(plain.state_dict(), strict=False)
    assert not unexpected and all("position_bias" in k for k in missing) and len(missing) == 4
    x = tokens()
    torch.testing.assert_close(biased(x).contact_logits, plain(x).contact_logits)
    biased(x).intensity.sum().backward()
    grad = biased.branches[0].layers[0].cross_attn.position_bias.grad
    assert grad is not None and grad.abs().sum() > 0


def test_a_large_position_bias_makes_each_query_read_the_token_it_favours() -> None:
    torch.manual_seed(0)
    attn = Attention(8, 2, bias_shape=(3, 5), bias_scale=30.0)
    with torch.no_grad():
        for q, t in enumerate((4, 0, 2)):  # query q favours token t by 30 · 1 logits
            attn.position_bias[:, q, t] = 1.0
    x, context = torch.randn(1, 3, 8), torch.randn(1, 5, 8)
    out = attn(x, context)
    values = context @ attn.kv.weight[8:].T + attn.kv.bias[8:]  # v of every token, heads side by side
    expected = attn.proj(values[:, [4, 0, 2]])
    torch.testing.assert_close(out, expected, atol=1e-4, rtol=1e-4)


def test_position_bias_refuses_tokens_of_another_count() -> None:
    g = small(num_tokens=10, position_bias=True)
    with pytest.raises(ValueError, match="num_tokens must match"):
        g(tokens(n=12))
    with pytest.raises(ConfigError, match="position_bias_scale"):
        GeneratorConfig(position_bias_scale=0.0)


def test_build_model_gives_the_generator_the_encoder_token_count() -> None:
    config = dataclasses.replace(SMALL, num_tokens=999, position_bias=True)
    model = build_model(_tiny_encoder_config(), config, freeze_encoder=False)
    assert model.generator.config.num_tokens == 4  # 28 px / patch 14 = 2 × 2 tokens
    assert model(torch.randn(2, 3, 28, 28)).pressure.shape == (2, 12, 64)


def test_dense_query_init_adds_a_learned_token_mix_to_each_query() -> None:
    torch.manual_seed(0)
    init = DenseQueryInit(n_queries=3, n_tokens=4)
    assert init.weight.shape == (3, 4) and not init.weight.any()  # starts at 0: the paper's queries
    with torch.no_grad():
        init.weight.copy_(torch.tensor([[1.0, 0, 0, 0], [0, 0, 0.5, 0.5], [0, 0, 0, -2.0]]))
    x = torch.randn(2, 4, 5)
    expected = torch.stack([x[:, 0], 0.5 * (x[:, 2] + x[:, 3]), -2.0 * x[:, 3]], dim=1)
    torch.testing.assert_close(init(x), expected)
    with pytest.raises(ValueError, match="num_tokens must match"):
        init(torch.randn(2, 5, 5))


def test_dense_query_init_starting_at_zero_leaves_the_output_unchanged_and_learns() -> None:
    plain = small(num_tokens=10)
    dense = small(num_tokens=10, dense_query_init=True)
    missing, unexpected = dense.load_state_dict(plain.state_dict(), strict=False)
    assert not unexpected
    assert sorted(missing) == ["branches.0.query_init.weight", "branches.1.query_init.weight"]
    x = tokens()
    torch.testing.assert_close(dense(x).intensity, plain(x).intensity)
    dense(x).intensity.sum().backward()
    grad = dense.branches[1].query_init.weight.grad
    assert grad is not None and grad.shape == (384, 10) and grad.abs().sum() > 0


def test_paper_config_has_no_dense_query_init_and_every_ablation_takes_one() -> None:
    assert not any("query_init" in name for name, _ in small().named_parameters())
    for ablation in ABLATIONS:
        g = small(ablation, num_tokens=10, dense_query_init=True)
        shapes = [p.shape for name, p in g.named_parameters() if "query_init" in name]
        assert shapes == ([(768, 10)] if ablation == "single-decoder" else [(384, 10), (384, 10)])
        assert g(tokens()).pressure.shape == (3, 12, 64)


def test_xavier_init_gives_unit_gain_layers_and_starts_the_intensity_head_at_zero() -> None:
    wide = dataclasses.replace(SMALL, d_model=64, readout_channels=32)
    normal = TactileDecoder(wide)
    xavier = TactileDecoder(dataclasses.replace(wide, weight_init="xavier"))
    q_normal = normal.branches[0].layers[0].cross_attn.q.weight.detach()
    q_xavier = xavier.branches[0].layers[0].cross_attn.q.weight.detach()
    assert abs(float(q_normal.std()) - 0.02) < 0.003
    assert abs(float(q_xavier.std()) - (2 / (64 + 64)) ** 0.5) < 0.02  # Glorot: sqrt(2 / (fan_in + fan_out))
    proj = xavier.readout.proj.weight.detach()  # a 1×1 conv 64 → 32
    assert abs(float(proj.std()) - (2 / (64 + 32)) ** 0.5) < 0.02
    assert not xavier.heads.intensity.weight.any() and not xavier.heads.intensity.bias.any()
    torch.manual_seed(0)
    intensity = xavier(torch.randn(4, 10, 24)).intensity
    torch.testing.assert_close(intensity, torch.full_like(intensity, math.log(2) / 10))  # no dead cell
    with pytest.raises(ConfigError, match="weight_init"):
        GeneratorConfig(weight_init="kaiming")


@pytest.mark.parametrize("ablation", ABLATIONS)
def test_every_ablation_builds_and_trains_with_the_tiny_presets_conv_encoder(ablation: str) -> None:
    from feltcli.model.losses import felt_loss

    encoder = EncoderConfig(architecture="conv", img_size=32, patch_size=8, embed_dim=16, conv_widths=(8, 16))
    generator = dataclasses.replace(GeneratorConfig.tiny(), ablation=ablation)  # dense init, bias, Glorot
    model = build_model(encoder, generator, freeze_encoder=False)
    assert model.generator.config.num_tokens == 16 and model.generator.config.token_dim == 16
    out = model(torch.randn(2, 3, 32, 32))
    assert out.pressure.shape == (2, 12, 64)
    felt_loss(out.contact_logits, out.intensity, torch.rand(2, 12, 64)).total.backward()
    assert model.encoder.stages[0].down.weight.grad is not None
