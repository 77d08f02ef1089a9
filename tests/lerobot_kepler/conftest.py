import pytest
import torch

from lerobot_kepler import KeplerEncoderConfig, KeplerEncoder


@pytest.fixture(scope="module")
def tiny_encoder():
    torch.manual_seed(0)
    return KeplerEncoder(KeplerEncoderConfig.tiny()).eval()


def _random_packet(batch=4, vision_tokens=196, vision_dim=192, seed=0):
    """A chunk packet with cached-style vision tokens, every stream fully valid except UR5-like masking."""
    g = torch.Generator().manual_seed(seed)
    motor_mask = torch.ones(batch, 8, 3, dtype=torch.bool)
    motor_mask[:, 6] = False
    ee_mask = torch.ones(batch, 13, dtype=torch.bool)
    ee_mask[:, 10:] = False
    return {
        "vision_tokens": torch.randn(batch, vision_tokens, vision_dim, generator=g),
        "motor": torch.randn(batch, 1, 8, 3, generator=g) * motor_mask[:, None],
        "motor_mask": motor_mask,
        "ee": torch.randn(batch, 13, 15, generator=g) * ee_mask[..., None],
        "ee_mask": ee_mask,
    }


@pytest.fixture
def random_packet():
    """Factory: random_packet(batch=4, seed=0) -> packet."""
    return _random_packet
