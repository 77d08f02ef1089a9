import pytest
import torch
from torch import nn

from lerobot_kepler.model.fuser import CrossAttention

from ... import tolerances as tol


def _perturbed(packet, key, rows=None):
    out = dict(packet)
    noise = torch.randn_like(packet[key]) * 5
    if rows is not None:
        keep = torch.zeros_like(packet[key], dtype=torch.bool)
        keep[rows] = True
        noise = noise * keep
    out[key] = packet[key] + noise
    return out


@pytest.mark.parametrize("hidden, keys", [(("m", "e"), ("motor", "ee")), (("v",), ("vision_tokens",)), (("e",), ("ee",)), (("m",), ("motor",))])
def test_hidden_modalities_have_no_influence(tiny_encoder, random_packet, hidden, keys):
    packet = random_packet()
    z = tiny_encoder.encode(packet, hide=hidden)
    for key in keys:
        assert torch.equal(tiny_encoder.encode(_perturbed(packet, key), hide=hidden), z)
    visible = next(k for k in ("vision_tokens", "motor", "ee") if k not in keys)
    assert not torch.equal(tiny_encoder.encode(_perturbed(packet, visible), hide=hidden), z)  # same computation, other input


def test_invalid_tokens_have_no_influence(tiny_encoder, random_packet):
    packet = random_packet()
    z = tiny_encoder.encode(packet)
    invalid_ee = dict(packet, ee=packet["ee"].clone())
    invalid_ee["ee"][:, 10:] = 1e3  # rows the mask marks as padding
    invalid_motor = dict(packet, motor=packet["motor"].clone())
    invalid_motor["motor"][:, 0, 6] = 1e3  # the masked seventh joint row of a 6-DOF robot
    assert torch.equal(tiny_encoder.encode(invalid_ee), z)
    assert torch.equal(tiny_encoder.encode(invalid_motor), z)


def test_everything_hidden_stays_finite(tiny_encoder, random_packet):
    packet = random_packet()
    packet["ee_mask"][:] = False
    z = tiny_encoder.encode(packet, hide=("v", "m", "e"))
    assert torch.isfinite(z).all()
    z_no_ee = tiny_encoder.encode(packet, hide=("v", "m"))  # ee visible but all rows invalid
    assert torch.isfinite(z_no_ee).all() and torch.equal(z_no_ee, z)


def test_latents_match_separate_encodes(tiny_encoder, random_packet):
    packet = random_packet()
    latents = tiny_encoder.latents(packet)
    expected = {"z": (), "z_hide_v": ("v",), "z_hide_m": ("m",), "z_hide_e": ("e",), "z_v": ("m", "e")}
    rounding = tol.encoder_outputs(latents["z"].abs().max(), tiny_encoder, images=False)  # one batched attention against five
    for name, hide in expected.items():
        torch.testing.assert_close(latents[name], tiny_encoder.encode(packet, hide=hide), rtol=0, atol=rounding, msg=name)
    assert (latents["z"] - latents["z_v"]).abs().max() > rounding


def test_unknown_modality_is_an_error(tiny_encoder, random_packet):
    with pytest.raises(ValueError, match="unknown modality"):
        tiny_encoder.encode(random_packet(), hide=("force",))


def test_cross_attention_matches_torch_multihead_attention_convention():
    """Our masks are True = attend; nn.MultiheadAttention's key_padding_mask is True = ignore."""
    torch.manual_seed(0)
    dim, heads, b, m, n = 32, 4, 3, 5, 11
    ours = CrossAttention(dim, heads)
    ref = nn.MultiheadAttention(dim, heads, batch_first=True)
    with torch.no_grad():
        ref.in_proj_bias.zero_()
        wk, wv = ours.to_kv.weight.chunk(2, dim=0)
        ref.in_proj_weight.copy_(torch.cat([ours.to_q.weight, wk, wv]))
        ref.out_proj.weight.copy_(ours.to_out.weight)
        ref.out_proj.bias.copy_(ours.to_out.bias)
    queries, context = torch.randn(b, m, dim), torch.randn(b, n, dim)
    attend = torch.rand(b, n) > 0.4
    attend[:, 0] = True
    expected, _ = ref(queries, context, context, key_padding_mask=~attend)
    torch.testing.assert_close(ours(queries[None], context, attend[None])[0], expected, rtol=0,
                               atol=tol.network(expected.abs().max(), *tol.matrix_products(ours, n)))


def test_paper_size_has_about_two_million_trainable_parameters():
    from lerobot_kepler import KeplerEncoderConfig
    from lerobot_kepler.model.fuser import KeplerFuser

    fuser = KeplerFuser(KeplerEncoderConfig(vision_dim=768))
    count = sum(p.numel() for p in fuser.parameters())
    assert 1.5e6 < count < 2.5e6


def _attention_case(seed=0, variants=3, b=4, m=5, n=13, dim=32, heads=4):
    torch.manual_seed(seed)
    attn = CrossAttention(dim, heads)
    queries, context = torch.randn(variants, b, m, dim), torch.randn(b, n, dim)
    attend = torch.rand(variants, b, n) > 0.5
    attend[..., -1] = True  # the fuser's always-visible null key
    return attn, queries, context, attend


def test_attention_weights_sum_to_one_over_visible_keys_and_are_zero_on_blocked():
    attn, queries, context, attend = _attention_case()
    _, weights = attn(queries, context, attend, return_attention=True)  # [V, B, h, M, N]
    assert weights.shape == (3, 4, 4, 5, 13)
    blocked = ~attend[:, :, None, None, :].expand_as(weights)
    assert blocked.any() and (weights[blocked] == 0).all()
    # softmax's sum of N exponentials and its divisions, then this sum of N weights in [0, 1]
    torch.testing.assert_close(weights.sum(-1), torch.ones(weights.shape[:-1]), rtol=0, atol=tol.summed(2 * attend.shape[-1] + 2, 1.0, torch.float32))
    assert (weights[~blocked] > 0).all()


def test_sdpa_path_equals_explicit_softmax_path():
    attn, queries, context, attend = _attention_case(seed=1)
    explicit, _ = attn(queries, context, attend, return_attention=True)
    torch.testing.assert_close(attn(queries, context, attend), explicit, rtol=0,
                               atol=tol.network(explicit.abs().max(), *tol.matrix_products(attn, context.shape[1])))


def test_fuser_pool_returns_the_same_latent_with_attention(tiny_encoder, random_packet):
    ctx = tiny_encoder.context(random_packet())
    attend = tiny_encoder.fuser.attend_mask(ctx, ("m", "e"))
    z, weights = tiny_encoder.fuser.pool(ctx.tokens, attend, return_attention=True)
    torch.testing.assert_close(z, tiny_encoder.fuser.pool(ctx.tokens, attend), rtol=0,
                               atol=tol.encoder_outputs(z.abs().max(), tiny_encoder, images=False))
    cfg = tiny_encoder.config
    assert len(weights) == cfg.depth and weights[-1].shape == (attend.shape[0], cfg.heads, cfg.num_queries, attend.shape[1] + 1)
    assert (weights[-1][..., ctx.slices["m"]] == 0).all()  # hidden motor tokens get no weight


# ---- the scene modality ----------------------------------------------------------------------------------


def _scene_encoder(scene_dim=5, seed=0):
    from lerobot_kepler import KeplerEncoder, KeplerEncoderConfig

    torch.manual_seed(seed)
    return KeplerEncoder(KeplerEncoderConfig.tiny(backbone_kwargs={"depth": 1}, scene_dim=scene_dim)).eval()


def _with_scene(packet, scene_dim=5, seed=1):
    g = torch.Generator().manual_seed(seed)
    b = packet["motor"].shape[0]
    mask = torch.ones(b, scene_dim, dtype=torch.bool)
    mask[:, -2:] = False  # a padded second object
    return {**packet, "scene": torch.randn(b, scene_dim, generator=g) * mask, "scene_mask": mask}


def test_the_scene_mask_is_honoured(random_packet):
    encoder = _scene_encoder()
    packet = _with_scene(random_packet())
    z = encoder.encode(packet)
    padded = dict(packet, scene=packet["scene"].clone())
    padded["scene"][:, -2:] = 1e3  # entries the mask marks as padding
    assert torch.equal(encoder.encode(padded), z)
    absent = {k: v for k, v in packet.items() if not k.startswith("scene")}
    none_valid = dict(packet, scene_mask=torch.zeros_like(packet["scene_mask"]))
    assert torch.equal(encoder.encode(absent), encoder.encode(none_valid))  # no scene = every entry absent
    moved = dict(packet, scene=packet["scene"].clone())
    moved["scene"][:, 0] += 1.0  # a present entry
    assert not torch.equal(encoder.encode(moved), z)


def test_scene_tokens_are_one_modality_with_its_own_slice(random_packet):
    encoder = _scene_encoder()
    ctx = encoder.context(_with_scene(random_packet()))
    assert ctx.slices["s"] == slice(ctx.tokens.shape[1] - 5, ctx.tokens.shape[1])
    tokens, valid = ctx.modality("s")
    assert tokens.shape[1:] == (5, encoder.config.dim) and valid[:, :3].all() and not valid[:, 3:].any()
    assert torch.equal(encoder.encode(_with_scene(random_packet(), seed=2), hide=("s",)), encoder.encode(_with_scene(random_packet()), hide=("s",)))
    with pytest.raises(ValueError, match="scene_dim=5"):
        encoder.encode({**random_packet(), "scene": torch.zeros(4, 6)})


def test_without_a_scene_the_context_is_the_three_modality_one(tiny_encoder, random_packet):
    packet = random_packet()
    ctx = tiny_encoder.context(_with_scene(packet))  # a scene column the encoder was not built to read
    n = ctx.tokens.shape[1]
    assert ctx.slices["s"] == slice(n, n) and n == 196 + 8 + 13
    assert torch.equal(tiny_encoder.encode(_with_scene(packet)), tiny_encoder.encode(packet))
    assert "s" not in tiny_encoder.fuser.modality_embed and not hasattr(tiny_encoder.fuser, "proj_s")


def test_a_scene_encoder_starts_from_the_weights_of_one_without():
    with_scene, without = _scene_encoder(scene_dim=5), _scene_encoder(scene_dim=0)
    ours = with_scene.fuser.state_dict()
    theirs = without.fuser.state_dict()
    assert set(ours) - set(theirs) == {"modality_embed.s", "proj_s", "pos_s"}
    assert all(torch.equal(ours[k], v) for k, v in theirs.items())
