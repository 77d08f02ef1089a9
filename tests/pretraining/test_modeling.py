"""The pretraining network: embeddings are PT-ViT's pooled patch tokens; bf16 autocast stays close to fp32."""

from __future__ import annotations

import torch

from lerobot_kepler.losses.sigreg import SlicedEppsPulley
from lerobot_kepler.losses.lejepa import lejepa_terms
from lerobot_kepler.pretraining import PretrainConfig
from lerobot_kepler.pretraining.modeling_pretrain import LeJEPANet, create_vit, local_view_size


def _net(tmp_path):
    torch.manual_seed(0)
    cfg = PretrainConfig.tiny(datasets=[str(tmp_path)], out=str(tmp_path / "o"), model_kwargs={"depth": 2, "patch_size": 8},
                              image_size=32, proj_hidden=64)
    vit, name, kwargs = create_vit(cfg)
    assert (name, kwargs) == ("vit_tiny_patch16_224", {"depth": 2, "patch_size": 8})
    return cfg, LeJEPANet(vit, cfg.proj_hidden, cfg.proj_dim)


def test_embedding_is_the_mean_of_patch_tokens_and_views_of_two_sizes_pass(tmp_path):
    cfg, net = _net(tmp_path)
    net.eval()
    x = torch.randn(3, 3, 32, 32)
    with torch.no_grad():
        tokens = net.vit.forward_features(x)[:, net.vit.num_prefix_tokens:]
        assert torch.equal(net.embed(x), tokens.mean(1))  # the same operations
        local = local_view_size(cfg, net.patch_size)
        assert local == 16  # 96/224 of 32 px, in whole 8 px patches
        emb, proj = net(torch.randn(2, 3, 3, 32, 32), torch.randn(4, 3, 3, local, local))
    assert emb.shape == (6, 3, 192) and proj.shape == (6, 3, cfg.proj_dim)


def test_bf16_autocast_loss_is_within_two_percent_of_fp32(tmp_path):
    _, net = _net(tmp_path)
    views = torch.randn(2, 64, 3, 32, 32, generator=torch.Generator().manual_seed(1))
    sigreg = SlicedEppsPulley(64)
    with torch.no_grad():
        fp32 = lejepa_terms(net(views)[1], 2, sigreg, step=0)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            proj = net(views)[1]
        bf16 = lejepa_terms(proj.float(), 2, sigreg, step=0)
    for k in ("invariance", "sigreg", "loss"):
        assert abs(bf16[k].item() - fp32[k].item()) <= 0.02 * abs(fp32[k].item()), k
