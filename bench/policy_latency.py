"""Inference cost of the policy (issue 6): 10-step DDIM sampling of one action chunk, in process, batch sizes
1 to 128, with the UNet frozen and the clouds' features cached as the workers serve it; p50 at batch 1 (target
<= 15 ms on this CPU), the same with the cache empty (a primitive's first chunk), the throughput curve, and the
floor the UNet's own matrix products set on this CPU.

Run: .venv/bin/python bench/policy_latency.py [--ckpt PATH] [--out FILE]
     writes bench/results/policy_latency.{json,png} (or FILE and the PNG beside it)
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.common import repo_path  # noqa: E402
from funcanon.policy.config import PolicyConfig  # noqa: E402
from funcanon.policy.model import FuncDiffuser, Observation  # noqa: E402
from funcanon.policy.train import load_policy  # noqa: E402

BATCHES = (1, 2, 4, 8, 16, 32, 64, 128)


def observation(batch: int, config: PolicyConfig, clouds: int = 2) -> Observation:
    """A batch of `clouds` distinct meshes (a batch from many clients holds few meshes, each many times)."""
    g = torch.Generator().manual_seed(0)
    cloud = torch.randn(clouds, config.n_points, 4, generator=g) * 0.05
    pick = torch.arange(batch) % clouds
    return Observation(torch.randn(batch, config.obs_horizon, 9, generator=g), cloud[pick], cloud[(pick + 1) % clouds],
                       torch.randn(batch, 384, generator=g))


def measure(model: FuncDiffuser, batch: int, repeats: int, cold: bool = False) -> dict[str, float]:
    """Sampling latency for a batch; `cold` empties the cloud-feature cache before each call (a primitive's
    first chunk), else the clouds are cached (every later chunk of it)."""
    obs = observation(batch, model.config)
    model.sample(obs)  # warm-up
    times = []
    for _ in range(repeats):
        if cold:
            model.cloud_cache.clear()
        t0 = time.perf_counter()
        model.sample(obs)
        times.append(time.perf_counter() - t0)
    p50 = float(np.median(times))
    return {"batch": batch, "p50_ms": round(1000 * p50, 2), "p90_ms": round(1000 * float(np.percentile(times, 90)), 2),
            "chunks_per_s": round(batch / p50, 1)}


def gemm_floor(model: FuncDiffuser, repeats: int) -> dict[str, float]:
    """What one UNet step costs at batch 1 as bare matrix products: each convolution's and linear layer's
    multiply-accumulates (MACs), and the time of a single `torch.addmm` of its im2col shape on this CPU, summed.
    No implementation of this network built on these kernels samples a chunk faster than `inference_steps` times
    this."""
    shapes: list[tuple[int, int, int]] = []  # (rows, inner, columns) of each layer's product

    def hook(mod: torch.nn.Module, inp: tuple[torch.Tensor, ...], out: torch.Tensor) -> None:
        if isinstance(mod, torch.nn.Conv1d):
            shapes.append((out.shape[-1], mod.in_channels * mod.kernel_size[0], mod.out_channels))
        elif isinstance(mod, torch.nn.ConvTranspose1d):
            shapes.append((inp[0].shape[-1], mod.in_channels, mod.out_channels * mod.kernel_size[0]))
        elif isinstance(mod, torch.nn.Linear):
            shapes.append((1, mod.in_features, mod.out_features))

    layers = [m for m in model.unet.modules() if isinstance(m, (torch.nn.Conv1d, torch.nn.ConvTranspose1d,
                                                                 torch.nn.Linear))]
    handles = [m.register_forward_hook(hook) for m in layers]
    with torch.inference_mode():
        model.unet(torch.randn(1, model.config.horizon, 11), torch.zeros(1, dtype=torch.long),
                   torch.randn(1, model.cond_dim))
    for h in handles:
        h.remove()
    total = 0.0
    for rows, inner, cols in shapes:
        a, b, bias = torch.randn(rows, inner), torch.randn(inner, cols), torch.randn(cols)
        times = []
        for _ in range(repeats + 5):
            t0 = time.perf_counter()
            torch.addmm(bias, a, b)
            times.append(time.perf_counter() - t0)
        total += float(np.median(times[5:]))
    macs = sum(r * i * c for r, i, c in shapes)
    return {"unet_macs_per_step": macs, "gemm_ms_per_step": round(1000 * total, 3),
            "gemm_gmacs_per_s": round(macs / total / 1e9, 2),
            "floor_ms_batch1": round(1000 * total * model.config.inference_steps, 2)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--ckpt", type=Path, default=ROOT / "funcanon" / "policy" / "default" / "model.pt")
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "policy_latency.json")
    args = ap.parse_args()
    model = load_policy(args.ckpt) if args.ckpt.exists() else FuncDiffuser(PolicyConfig()).eval()
    plain = measure(model, 1, args.repeats, cold=True)  # the UNet eager and no cache: how sampling ran before
    model.freeze_for_inference()  # as the policy workers serve it
    rows = [measure(model, b, args.repeats if b <= 16 else max(5, args.repeats // 4)) for b in BATCHES]
    cold = measure(model, 1, args.repeats, cold=True)
    floor = gemm_floor(model, 4 * args.repeats)
    result = {"bench": "policy_latency", "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
              "checkpoint": repo_path(args.ckpt) if args.ckpt.exists() else "random init (same shapes)",
              "torch_threads": torch.get_num_threads(), "cpu_count": os.cpu_count(),
              "inference_steps": model.config.inference_steps, "target_p50_ms_batch1": 15,
              "unet": "frozen TorchScript (freeze_for_inference)",
              "clouds": "features cached (a primitive's later chunks)",
              "batch1_cold_cache": cold, "batch1_eager_uncached": plain, "gemm_floor": floor, "rows": rows}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(9, 3.5), dpi=100)
    a.plot([r["batch"] for r in rows], [r["p50_ms"] for r in rows], "o-")
    a.set_xscale("log", base=2)
    a.set_xlabel("batch")
    a.set_ylabel("p50 latency (ms)")
    b.plot([r["batch"] for r in rows], [r["chunks_per_s"] for r in rows], "o-")
    b.set_xscale("log", base=2)
    b.set_xlabel("batch")
    b.set_ylabel("chunks / s")
    fig.suptitle("FuncDiffuser, 10-step DDIM, CPU")
    fig.tight_layout()
    fig.savefig(args.out.with_suffix(".png"))
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
