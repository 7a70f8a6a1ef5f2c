"""Inference cost of the policy (issue 6): 10-step DDIM sampling of one action chunk, in process, batch sizes
1 to 128, with the clouds' features cached as the workers serve them: the UNet frozen (TorchScript), and the
whole loop compiled ahead of time (`funcanon compile`; made here when the cache lacks it, about 10 minutes);
p50 at batch 1 (target <= 15 ms on this CPU) of each, and the two head to head at batch 1, alternating; the same
with the cache empty (a primitive's first chunk), the throughput curves, and the floor the UNet's own matrix
products set on this CPU.

Run: .venv/bin/python -m bench.policy_latency [--ckpt PATH] [--out DIR] [--no-compile]
     [--name NAME] [--record]; writes NAME.json and NAME.png
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from bench.common import repo_path
from bench.stamp import ROOT, add_output_options, commit, machine, machine_speed, output
from funcanon.policy.checkpoint import load_policy
from funcanon.policy.compiled import attach_compiled, compile_checkpoint, package_paths
from funcanon.policy.config import PolicyConfig
from funcanon.policy.model import FuncDiffuser, Observation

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


def compiled_rows(frozen: FuncDiffuser, args: argparse.Namespace) -> dict[str, Any]:
    """The compiled packages' rows, and batch 1 head to head with the frozen UNet (`frozen`), alternating five
    times so that both see the same spells of this shared machine; compiles the checkpoint first where needed."""
    made = None
    if not all(p.exists() for p in package_paths(args.ckpt).values()) and not args.no_compile:
        made = compile_checkpoint(args.ckpt)
    fast = load_policy(args.ckpt)
    fast.freeze_for_inference()
    kinds = attach_compiled(fast, args.ckpt)
    if not kinds:
        return {"packages": []}
    rows = [measure(fast, b, args.repeats if b <= 16 else max(5, args.repeats // 4)) for b in BATCHES]
    pairs = [(measure(frozen, 1, args.repeats)["p50_ms"], measure(fast, 1, args.repeats)["p50_ms"]) for _ in range(5)]
    frozen_ms, compiled_ms = float(np.median([p[0] for p in pairs])), float(np.median([p[1] for p in pairs]))
    return {"packages": kinds, "compiled_here": made, "rows": rows,
            "batch1_cold_cache": measure(fast, 1, args.repeats, cold=True),
            "batch1_head_to_head": {"frozen_p50_ms": frozen_ms, "compiled_p50_ms": compiled_ms,
                                    "speedup": round(frozen_ms / compiled_ms, 2), "rounds": pairs}}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--ckpt", type=Path, default=ROOT / "funcanon" / "policy" / "default" / "model.pt")
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--name", default="policy_latency", help="the results' file names (NAME.json, NAME.png)")
    add_output_options(ap, "policy_latency")
    ap.add_argument("--no-compile", action="store_true", help="measure the compiled loop only if already cached")
    args = ap.parse_args()
    speed = machine_speed()
    model = load_policy(args.ckpt) if args.ckpt.exists() else FuncDiffuser(PolicyConfig()).eval()
    plain = measure(model, 1, args.repeats, cold=True)  # the UNet eager and no cache: how sampling ran before
    model.freeze_for_inference()  # as the policy workers serve it without a compiled package
    rows = [measure(model, b, args.repeats if b <= 16 else max(5, args.repeats // 4)) for b in BATCHES]
    cold = measure(model, 1, args.repeats, cold=True)
    floor = gemm_floor(model, 4 * args.repeats)
    compiled: dict[str, Any] = compiled_rows(model, args) if args.ckpt.exists() else {"packages": []}
    result = {"bench": "policy_latency", "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
              "code": commit(ROOT),
              "checkpoint": repo_path(args.ckpt) if args.ckpt.exists() else "random init (same shapes)",
              "torch_threads": torch.get_num_threads(), "cpu_count": os.cpu_count(),
              "inference_steps": model.config.inference_steps, "target_p50_ms_batch1": 15,
              "unet": "frozen TorchScript (freeze_for_inference)",
              "clouds": "features cached (a primitive's later chunks)",
              "batch1_cold_cache": cold, "batch1_eager_uncached": plain, "gemm_floor": floor, "rows": rows,
              "compiled": compiled, "machine": machine(speed)}
    path = output(args, "policy_latency") / f"{args.name}.json"
    path.write_text(json.dumps(result, indent=1) + "\n")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    fig, (a, b) = plt.subplots(1, 2, figsize=(9, 3.5), dpi=100)
    curves = [("frozen UNet", rows)] + ([("compiled loop", compiled["rows"])] if compiled.get("rows") else [])
    for label, curve in curves:
        a.plot([r["batch"] for r in curve], [r["p50_ms"] for r in curve], "o-", label=label)
        b.plot([r["batch"] for r in curve], [r["chunks_per_s"] for r in curve], "o-", label=label)
    a.axhline(15, color="grey", lw=0.8, ls="--", label="target at batch 1")
    a.set_yscale("log")
    a.yaxis.set_major_formatter(matplotlib.ticker.ScalarFormatter())
    for ax in (a, b):
        ax.set_xscale("log", base=2)
        ax.set_xticks(BATCHES, [str(n) for n in BATCHES])
    a.set_xlabel("batch")
    a.set_ylabel("p50 latency (ms)")
    a.legend()
    b.set_xlabel("batch")
    b.set_ylabel("chunks / s")
    fig.suptitle("FuncDiffuser, 10-step DDIM, CPU")
    fig.tight_layout()
    fig.savefig(path.with_suffix(".png"))
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
