"""The ACT throughput bench at toy size: one z_v-vs-images figure per frame size, each ratio its rates'."""

from __future__ import annotations

import pytest

from bench import policy_training


@pytest.mark.slow
def test_every_frame_size_gets_its_ratio_to_the_same_z_v_rate():
    result = policy_training.run(sizes=(32, 48), episodes=2, steps=4, tiny=True)
    rates = result["samples_per_s"]
    assert len(rates["act_z_v"]) == 2 and min(rates["act_z_v"]) > 0  # measured first and last
    z_v = sum(rates["act_z_v"]) / 2
    assert [f["what"].rsplit(" ", 3)[1] for f in result["figures"]] == ["32px", "48px"]
    for size, figure in zip((32, 48), result["figures"]):
        images = rates[f"act_images_{size}px"]
        assert images > 0 and figure["ratio"] == f"{z_v / images:.2f}x"
    assert result["encoded_frames"] > 0 and result["encode_wall_s"] > 0
