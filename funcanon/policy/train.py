"""Training FuncDiffuser: AdamW with a cosine schedule and warm-up, EMA weights, normalisers fitted on the data and
saved in the checkpoint. Every step is a function of (seed, step) and the weights, so an interrupted run resumes
to the same result; CPU by default, CUDA when present."""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from funcanon.policy.checkpoint import save_file, save_policy
from funcanon.policy.config import PolicyConfig
from funcanon.policy.dataset import DataError, PolicyDataset, as_observation, load_steps, symmetric_yaw
from funcanon.policy.model import FuncDiffuser


def _batch(ds: PolicyDataset, seed: int, step: int, size: int) -> dict[str, torch.Tensor]:
    """Batch `step` of the run: epochs are fixed permutations of the samples, augmentation seeded by the step."""
    per_epoch = max(1, len(ds) // size)
    epoch, pos = divmod(step, per_epoch)
    order = np.random.default_rng([seed, epoch]).permutation(len(ds))[pos * size:(pos + 1) * size]
    ds.rng = np.random.default_rng([seed, step, 1])
    items = [ds[int(k)] for k in order]
    return {k: torch.from_numpy(np.stack([it[k] for it in items])) for k in items[0]}


def fit_normalizers(model: FuncDiffuser, ds: PolicyDataset) -> None:
    poses = torch.from_numpy(np.concatenate([s.relative for s in ds.steps]))
    actions = torch.from_numpy(np.concatenate([np.c_[s.relative, s.channels] for s in ds.steps]))
    model.pose_normalizer.fit(poses)
    model.action_normalizer.fit(actions)


def train(data: Path | Sequence[Path], out: Path, steps: int = 4000, seed: int = 0, config: PolicyConfig | None = None,
          device: str | None = None, checkpoint_every: int = 500,
          progress: Callable[[int, int, float], None] | None = None) -> Path:
    """Train on a data set, or on several together; writes `out/checkpoint.pt` (resumable), `out/model.pt` (EMA
    weights, config, normalisers), `out/loss.png` and `out/train.json`. Returns the path of model.pt."""
    dirs = [data] if isinstance(data, Path) else list(data)
    yaws = {symmetric_yaw(d) for d in dirs}
    if len(yaws) != 1:
        raise DataError("the data sets read symmetric objects' frames differently (formats before 6 and after): "
                        "make the older one again")
    config = replace(config or PolicyConfig(), symmetric_yaw=yaws.pop())
    # training's own parts of diffusers, imported here: `diffusers.training_utils` loads its models and transformers
    # (about 55 MB), which a process that only loads and samples a checkpoint (a worker, an episode) does without
    from diffusers.optimization import get_cosine_schedule_with_warmup
    from diffusers.training_utils import EMAModel

    device = device or ("cuda" if torch.cuda.is_available() else "cpu")
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(seed)
    ds = PolicyDataset([s for d in dirs for s in load_steps(d, config.n_points)], config, augment=True, seed=seed)
    model = FuncDiffuser(config)
    fit_normalizers(model, ds)
    model.to(device)
    optimizer = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    schedule = get_cosine_schedule_with_warmup(optimizer, min(200, steps // 10), steps)
    ema = EMAModel(model.parameters(), decay=config.ema_decay)
    run = {"data": str(dirs[0]) if len(dirs) == 1 else [str(d) for d in dirs], "samples": len(ds), "seed": seed,
           "steps": steps, "config": config.to_dict()}
    losses: list[float] = []
    start, ckpt = 0, out / "checkpoint.pt"
    if ckpt.exists():
        state = torch.load(ckpt, map_location=device, weights_only=True)
        if state["run"] == run:
            model.load_state_dict(state["model"])
            optimizer.load_state_dict(state["optimizer"])
            schedule.load_state_dict(state["schedule"])
            ema.load_state_dict(state["ema"])
            start, losses = state["step"], state["losses"]
    t0 = time.perf_counter()
    model.train()
    for step in range(start, steps):
        batch = {k: v.to(device) for k, v in _batch(ds, seed, step, config.batch_size).items()}
        gen = torch.Generator(device=device).manual_seed(seed * 1_000_003 + step)
        loss = model.loss(as_observation(batch), batch["actions"], generator=gen)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        optimizer.step()
        schedule.step()
        ema.step(model.parameters())
        losses.append(loss.item())
        if progress:
            progress(step + 1, steps, float(np.mean(losses[-50:])))
        if (step + 1) % checkpoint_every == 0 or step + 1 == steps:
            save_file({"run": run, "model": model.state_dict(), "optimizer": optimizer.state_dict(),
                       "schedule": schedule.state_dict(), "ema": ema.state_dict(), "step": step + 1,
                       "losses": losses}, ckpt)
    ema.copy_to(model.parameters())
    path = save_policy(model, out / "model.pt", run)
    plot_losses(losses, out / "loss.png")
    (out / "train.json").write_text(json.dumps({**run, "final_loss": float(np.mean(losses[-100:])),
                                                "seconds_this_run": round(time.perf_counter() - t0, 1),
                                                "device": device}, indent=1) + "\n")
    return path


def plot_losses(losses: list[float], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=100)
    ax.plot(losses, lw=0.5, alpha=0.4, label="batch")
    if len(losses) >= 50:
        ax.plot(np.arange(49, len(losses)), np.convolve(losses, np.ones(50) / 50, mode="valid"), label="mean of 50")
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("denoising loss (MSE)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
