"""The latency bench's compute floor counts what torch's own FLOP counter counts."""

from __future__ import annotations

import torch
from torch.utils.flop_counter import FlopCounterMode

from bench.policy_latency import gemm_floor
from funcanon.policy.config import PolicyConfig
from funcanon.policy.model import FuncDiffuser


def test_the_floor_counts_every_multiply_accumulate_of_a_unet_pass() -> None:
    model = FuncDiffuser(PolicyConfig(horizon=8, n_points=64, down_dims=(16, 32), cloud_features=32)).eval()
    floor = gemm_floor(model, repeats=2)
    with torch.inference_mode(), FlopCounterMode(display=False) as counter:
        model.unet(torch.randn(1, 8, 11), torch.zeros(1, dtype=torch.long), torch.randn(1, model.cond_dim))
    assert floor["unet_macs_per_step"] == counter.get_total_flops() // 2
    assert floor["gemm_ms_per_step"] > 0
    steps = model.config.inference_steps  # the floor is every DDIM step's products (both rounded to 0.001 ms)
    assert abs(floor["floor_ms_batch1"] - steps * floor["gemm_ms_per_step"]) <= 0.01 * steps
