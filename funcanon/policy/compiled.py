"""Ahead-of-time compiled sampling (AOTInductor): a checkpoint's whole DDIM loop -- its UNet passes unrolled,
diffusers' DDIM step traced in, the action normaliser at the end -- compiled once into a `.pt2` package of native
code, which a process loads in about a second. At batch 1 a chunk is then one call, without Python or PyTorch's
per-operator dispatch between the ~1,300 small operations of ten UNet passes (bench/policy_latency.py measures the
gain). Compiling takes minutes and a C++ compiler; loading needs neither. Packages live in a cache keyed by the
checkpoint's bytes, the torch version and the CPU's instruction set, so a stale one is never picked up."""

from __future__ import annotations

import copy
import hashlib
import logging
import os
import time
from collections.abc import Callable
from functools import lru_cache
from pathlib import Path
from typing import Any, cast

import torch
from torch import nn

from funcanon.policy.checkpoint import load_policy
from funcanon.policy.model import ACTION_DIM, FuncDiffuser, ddim_sample
from funcanon.policy.unet import ConditionalUnet1D, with_im2col_convs

log = logging.getLogger(__name__)

MAX_BATCH = 256  # the largest batch a package takes; larger ones sample on the frozen UNet
KINDS = {"single": (1, 1), "batched": (2, MAX_BATCH)}  # the packages a checkpoint gets, and the batches each takes
_EXAMPLE_BATCH = 3  # torch.export fixes a dimension traced at size 1: trace at 3 to keep the batch free
# the batch sizes the batched package runs at, about 1.25x apart; a batch between two is padded up to the next. A
# package keeps memory for every batch size it has met (oneDNN's cache of products among it), so a few sizes bound
# a worker's memory, at about 6 % more rows on average and 20 % at most (docs/experiments.md: "batch ladder")
BATCH_LADDER = (2, 3, 4, 5, 6, 8, 10, 12, 16, 20, 24, 28, 32, 40, 48, 56, 64, 80, 96, 112, 128, 160, 192, 224,
                MAX_BATCH)
# the folded weights (about 110 MB a package) in a file of their own beside the native library, not inside it: a
# process copies them into memory on loading either way, and inside the library their pages stay resident too
WEIGHTS_BESIDE_LIBRARY = {"aot_inductor.package_constants_in_so": False,
                          "aot_inductor.package_constants_on_disk_format": "binary_blob"}

Sampler = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]  # a package: (noise, cond) -> chunks


class CompileError(RuntimeError):
    """A package that cannot be made (no C++ compiler, an export failure) or loaded; the message says which."""


class SamplingLoop(nn.Module):
    """(noise (B, horizon, 11), condition (B, cond_dim)) -> action chunks (B, horizon, 11): what
    `FuncDiffuser.sample` does after encoding the observation, as one graph to export."""

    def __init__(self, model: FuncDiffuser) -> None:
        super().__init__()
        self.unet = cast(ConditionalUnet1D, with_im2col_convs(model.unet)).eval()
        self.normalizer = copy.deepcopy(model.action_normalizer)
        self.sampler = copy.deepcopy(model.sampler)  # its own: forward points its tables at this module's buffers
        self.timesteps = list(model.timesteps)
        # the schedule's tables as buffers: the compiler's freezing folds buffers in as constants, not stray tensors
        self.register_buffer("alphas_cumprod", self.sampler.alphas_cumprod.clone())
        self.register_buffer("final_alpha_cumprod", torch.as_tensor(self.sampler.final_alpha_cumprod).clone())

    def forward(self, noise: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        self.sampler.alphas_cumprod, self.sampler.final_alpha_cumprod = self.alphas_cumprod, self.final_alpha_cumprod
        x = ddim_sample(self.unet.modulations, self.unet.denoise, self.sampler, self.timesteps, noise, cond)
        result: torch.Tensor = self.normalizer.inverse(x)
        return result


def package_paths(ckpt: Path, cache_dir: Path | None = None) -> dict[str, Path]:
    """Where checkpoint `ckpt`'s packages (one per kind of KINDS) for this torch and CPU live: `cache_dir`, else
    $FUNCANON_COMPILED_DIR, else ~/.cache/funcanon/compiled. Reads the checkpoint once to name them."""
    digest = hashlib.sha256(Path(ckpt).read_bytes()).hexdigest()[:16]
    isa = torch.backends.cpu.get_cpu_capability().lower()
    default = Path.home() / ".cache" / "funcanon" / "compiled"
    root = cache_dir or Path(os.environ.get("FUNCANON_COMPILED_DIR") or default)
    stem = f"{digest}-torch{torch.__version__.replace('+', '_')}-{isa}"
    return {kind: root / f"{stem}-{kind}.pt2" for kind in KINDS}


def compile_policy(model: FuncDiffuser, out: Path, kind: str) -> Path:
    """Export `model`'s sampling loop for the batches of `kind` and compile it into the package `out` (written
    whole or not at all). One chunk at a time ("single") is traced at batch 1 and autotuned, which lets the compiler
    choose its own small matrix-product kernels; the batched package keeps the batch free and takes the library's
    products (torch 2.13's autotuning fails on a free batch: "wrong ndim" in its product template)."""
    loop = SamplingLoop(model).eval()
    n = 1 if kind == "single" else _EXAMPLE_BATCH
    example = (torch.zeros(n, model.config.horizon, ACTION_DIM), torch.zeros(n, model.cond_dim))
    if kind == "single":
        shapes = None
    else:
        low, high = KINDS[kind]
        batch = torch.export.Dim("batch", min=low, max=high)
        shapes = ({0: batch}, {0: batch})
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.stem}.{os.getpid()}.tmp.pt2")  # the packager takes names ending in .pt2
    try:
        with torch.no_grad():
            program = torch.export.export(loop, example, dynamic_shapes=shapes)
            torch._inductor.aoti_compile_and_package(program, package_path=str(tmp), inductor_configs={
                "freezing": True, "max_autotune": kind == "single", **WEIGHTS_BESIDE_LIBRARY})
    except Exception as e:  # the compiler's failures come as many types; one line says which
        tmp.unlink(missing_ok=True)
        raise CompileError(f"could not compile the sampler: {type(e).__name__}: {str(e).splitlines()[0][:300]}"
                           ) from None
    os.replace(tmp, out)
    return out


def load_compiled(path: Path) -> Sampler:
    """The compiled sampling loop in `path`, ready to call as (noise, condition) -> actions."""
    try:
        runner: Sampler = torch._inductor.aoti_load_package(str(path))
    except Exception as e:  # a truncated or foreign file fails inside the loader in many ways
        raise CompileError(f"{path} is not a compiled sampler: {type(e).__name__}") from None
    return runner


def padded(runner: Sampler, sizes: tuple[int, ...] = BATCH_LADDER) -> Sampler:
    """`runner` called only at the batch sizes `sizes` (ascending): a batch is padded with rows of zeros up to the
    next size and its answer cut back to its own rows (every row is sampled on its own, so they are the same)."""
    def run(noise: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        n = len(cond)
        size = next((s for s in sizes if s >= n), n)
        if size == n:
            return runner(noise, cond)
        def pad(t: torch.Tensor) -> torch.Tensor:
            return torch.cat([t, t.new_zeros((size - n, *t.shape[1:]))])
        return runner(pad(noise), pad(cond))[:n]
    return run


def attach_compiled(model: FuncDiffuser, ckpt: Path, cache_dir: Path | None = None) -> list[str]:
    """Sample `model` (loaded from `ckpt`) through the compiled packages `funcanon compile` made for it; the kinds
    attached, none where there is no package or it does not load (the model then samples as it did)."""
    attached = []
    for kind, path in package_paths(ckpt, cache_dir).items():
        if not path.exists():
            continue
        try:
            runner = load_compiled(path)
            model.use_compiled(runner if kind == "single" else padded(runner), KINDS[kind])
        except CompileError as e:
            log.warning("compiled sampler not used", extra={"error": str(e)})
            continue
        attached.append(kind)
    if attached:
        log.info("sampling through compiled packages", extra={"ckpt": str(ckpt), "packages": attached})
    return attached


def compile_checkpoint(ckpt: Path, cache_dir: Path | None = None,
                       progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Compile checkpoint `ckpt`'s packages (KINDS) into its cache place and check each against the eager model it
    came from: the largest difference of their chunks from the same noise (about 1e-6 is float rounding)."""
    model = load_policy(ckpt)
    report: dict[str, Any] = {"checkpoint": str(ckpt), "packages": []}
    for kind, out in package_paths(ckpt, cache_dir).items():
        low, high = KINDS[kind]
        if progress:
            progress(kind)
        t0 = time.perf_counter()
        path = compile_policy(model, out, kind)
        seconds = time.perf_counter() - t0
        g = torch.Generator().manual_seed(0)
        n = min(3, high)
        noise = torch.randn(n, model.config.horizon, ACTION_DIM, generator=g)
        cond = torch.randn(n, model.cond_dim, generator=g)
        with torch.inference_mode():
            diff = float((load_compiled(path)(noise, cond) - model.denoise_chunks(noise, cond)).abs().max())
        report["packages"].append({"kind": kind, "batches": [low, high], "package": str(path),
                                   "compile_seconds": round(seconds, 1), "max_abs_diff": diff})
    return report


def frozen_policy(path: Path) -> FuncDiffuser:
    """The policy at `path` as the policy workers serve it: its UNet frozen (on a CPU about twice as fast as the
    eager network), and sampled through its compiled package where `funcanon compile` made one; loaded once per
    process for each version of the file: closed-loop evaluation runs many episodes of one checkpoint."""
    path = Path(path).resolve()
    return _frozen(path, path.stat().st_mtime_ns if path.exists() else 0)


@lru_cache(maxsize=4)
def _frozen(path: Path, _version: int) -> FuncDiffuser:
    model = load_policy(path)
    model.freeze_for_inference()
    attach_compiled(model, path)
    return model
