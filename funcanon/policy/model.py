"""FuncDiffuser: the encoders, the conditional UNet and the DDIM noise schedule (diffusers), with the per-dimension
normaliser that travels in the checkpoint."""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
from diffusers import DDIMScheduler
from torch import nn

from funcanon.policy.config import ACTION_DIM, POSE_DIM, PolicyConfig
from funcanon.policy.encoders import CloudMemo, PointCloudEncoder, pose_mlp
from funcanon.policy.unet import ConditionalUnet1D, with_im2col_convs

VERB_EMBEDDING = 384  # MiniLM


class Normalizer(nn.Module):
    """Maps each dimension's [min, max] over the training data to [-1, 1]; constant dimensions pass unscaled."""

    low: torch.Tensor
    high: torch.Tensor

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.register_buffer("low", torch.zeros(dim))
        self.register_buffer("high", torch.ones(dim))

    def fit(self, x: torch.Tensor) -> Normalizer:
        flat = x.reshape(-1, x.shape[-1])
        low, high = flat.min(0).values, flat.max(0).values
        flat_range = (high - low) < 1e-6
        self.low.copy_(torch.where(flat_range, low - 1.0, low))
        self.high.copy_(torch.where(flat_range, low + 1.0, high))
        return self

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.low) / (self.high - self.low) * 2.0 - 1.0

    def inverse(self, x: torch.Tensor) -> torch.Tensor:
        return (x + 1.0) / 2.0 * (self.high - self.low) + self.low


@dataclass
class Observation:
    """A batch of policy states: relative poses (B, obs_horizon, 9), both clouds (B, N, 4: x, y, z, mask) and the
    verb embedding (B, 384)."""

    poses: torch.Tensor
    actor_points: torch.Tensor
    object_points: torch.Tensor
    verb: torch.Tensor


def _encode_unique(encoder: nn.Module, points: torch.Tensor, cache: CloudMemo[torch.Tensor] | None = None
                   ) -> torch.Tensor:
    """Encode each distinct cloud of a batch once (a batch holds few meshes, each many times), through `cache`
    where given."""
    unique, inverse = torch.unique(points.flatten(1), dim=0, return_inverse=True)
    clouds = unique.view(len(unique), *points.shape[1:])
    features = encoder(clouds) if cache is None else torch.stack(cache.lookup(clouds, encoder, id(encoder)))
    return features[inverse]


class FuncDiffuser(nn.Module):
    def __init__(self, config: PolicyConfig) -> None:
        super().__init__()
        self.config = config
        self.pose_encoder = pose_mlp(config.obs_horizon * POSE_DIM, config.pose_features)
        self.actor_encoder = PointCloudEncoder(config.cloud_features)
        self.object_encoder = PointCloudEncoder(config.cloud_features)
        self.verb_encoder = nn.Linear(VERB_EMBEDDING, config.verb_features)
        cond = config.pose_features + 2 * config.cloud_features + config.verb_features
        self.unet = ConditionalUnet1D(ACTION_DIM, cond, config.down_dims, config.kernel_size,
                                      config.diffusion_step_features)
        self.pose_normalizer = Normalizer(POSE_DIM)
        self.action_normalizer = Normalizer(ACTION_DIM)
        self.scheduler = DDIMScheduler(num_train_timesteps=config.train_timesteps, beta_schedule="squaredcos_cap_v2",
                                       prediction_type=config.prediction_type, clip_sample=True)
        self.cond_dim = cond
        self._frozen_unet: torch.jit.ScriptModule | None = None
        self._compiled: list[tuple[int, int, Callable[[torch.Tensor, torch.Tensor], torch.Tensor]]] = []
        # sampling: DDIM's step reads its schedule and keeps no state, so one set-up sampler serves every call
        self.sampler = DDIMScheduler.from_config(self.scheduler.config)  # type: ignore[attr-defined]
        self.sampler.set_timesteps(config.inference_steps)
        self.timesteps = [int(t) for t in self.sampler.timesteps]
        self.cloud_cache: CloudMemo[torch.Tensor] = CloudMemo(256)  # features of the clouds sampling met

    def train(self, mode: bool = True) -> FuncDiffuser:
        """Switch mode; the cached cloud features go, and into training the frozen and compiled forms with them
        (weights change only while training)."""
        if mode:
            self._drop_inference_forms()
        else:
            self.cloud_cache.clear()
        return super().train(mode)

    def load_state_dict(self, *args: Any, **kwargs: Any) -> Any:
        self._drop_inference_forms()
        return super().load_state_dict(*args, **kwargs)

    def condition(self, obs: Observation) -> torch.Tensor:
        """The observation features the UNet is conditioned on; sampling in eval mode takes the cloud features from
        the cache (in training mode the weights move, and the features need their gradients)."""
        poses = self.pose_normalizer(obs.poses).flatten(1)
        cache = self.cloud_cache if torch.is_inference_mode_enabled() and not self.training else None
        actor = _encode_unique(self.actor_encoder, obs.actor_points, cache)
        obj = _encode_unique(self.object_encoder, obs.object_points, cache)
        return torch.cat([self.pose_encoder(poses), actor, obj, self.verb_encoder(obs.verb)], dim=-1)

    def loss(self, obs: Observation, actions: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """The denoising loss (MSE) on a batch of action chunks (B, horizon, 11)."""
        target = self.action_normalizer(actions)
        noise = torch.randn(target.shape, generator=generator, device=target.device)
        steps = torch.randint(0, self.config.train_timesteps, (len(target),), generator=generator,
                              device=target.device)
        noisy = self.scheduler.add_noise(target, noise, steps)  # type: ignore[attr-defined]
        pred = self.unet(noisy, steps, self.condition(obs))
        goal = target if self.config.prediction_type == "sample" else noise
        return nn.functional.mse_loss(pred, goal)

    def freeze_for_inference(self, batch: int = 8) -> None:
        """Trace and freeze the UNet (TorchScript) for sampling, its convolutions as one matrix product each
        (`with_im2col_convs`): faster on a CPU (bench/policy_latency.py measures by how much), the same answers to
        1e-6. Servers call it once; training never uses it."""
        with torch.inference_mode(), warnings.catch_warnings():
            x = torch.randn(batch, self.config.horizon, ACTION_DIM)
            films = self.unet.eval().modulations(torch.zeros(batch, dtype=torch.long),
                                                 torch.randn(batch, self.cond_dim))
            # torch 2.13 marks TorchScript deprecated (torch.compile needs a C++ toolchain and minutes per worker
            # here); the trace has no data-dependent branches, which is what its TracerWarning is about
            warnings.simplefilter("ignore", DeprecationWarning)
            warnings.simplefilter("ignore", torch.jit.TracerWarning)
            traced = torch.jit.trace_module(with_im2col_convs(self.unet), {"denoise": (x, films)})
            frozen = torch.jit.optimize_for_inference(torch.jit.freeze(traced, preserved_attrs=["denoise"]),
                                                      other_methods=["denoise"])
            for n in (1, batch, 1):  # TorchScript optimises on its first calls: make them here, not on a request
                frozen.denoise(x[:n], [f[:n] for f in films])
        object.__setattr__(self, "_frozen_unet", frozen)  # not a submodule: no weights of its own to save

    def use_compiled(self, runner: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
                     batches: tuple[int, int]) -> None:
        """Sample through `runner`, a compiled sampling loop of these weights (`funcanon.policy.compiled`), for
        batch sizes in `batches` (lowest, highest) on the CPU; the frozen or eager UNet serves the rest."""
        self._compiled.append((*batches, runner))

    @property
    def compiled(self) -> bool:
        """Whether some batch sizes sample through a compiled package (`use_compiled`)."""
        return bool(self._compiled)

    def compiled_for(self, batches: range) -> bool:
        """Whether every batch size in `batches` samples through a compiled package (then a frozen UNet would
        only hold memory)."""
        return all(any(low <= n <= high for low, high, _ in self._compiled) for n in batches)

    def _drop_inference_forms(self) -> None:
        """The frozen UNet and the compiled loop hold copies of the weights: they go when the weights may change."""
        self.cloud_cache.clear()
        object.__setattr__(self, "_frozen_unet", None)
        self._compiled.clear()

    @torch.inference_mode()
    def sample(self, obs: Observation, generator: torch.Generator | None = None,
               noise: torch.Tensor | None = None) -> torch.Tensor:
        """Action chunks (B, horizon, 11) by DDIM in `inference_steps` steps, from `noise` (B, horizon, 11) or
        noise drawn from `generator`. DDIM is deterministic from its start, so given noise fixes the answer."""
        cond = self.condition(obs)
        x = noise.to(cond.device) if noise is not None else \
            torch.randn((len(cond), self.config.horizon, ACTION_DIM), generator=generator, device=cond.device)
        return self.denoise_chunks(x, cond)

    @torch.inference_mode()
    def denoise_chunks(self, noise: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """Action chunks from noise (B, horizon, 11) and observation features (B, cond_dim), through the compiled
        loop, the frozen UNet or the eager one, whichever this model has (the same answers to about 1e-6)."""
        for low, high, runner in self._compiled if cond.device.type == "cpu" else []:
            if low <= len(cond) <= high:
                return runner(noise, cond)
        denoise = self.unet.denoise if self._frozen_unet is None else self._frozen_unet.denoise
        x = ddim_sample(self.unet.modulations, denoise, self.sampler, self.timesteps, noise, cond)
        return self.action_normalizer.inverse(x)


def ddim_sample(modulations: Callable[[torch.Tensor, torch.Tensor], list[torch.Tensor]],
                denoise: Callable[[torch.Tensor, list[torch.Tensor]], torch.Tensor], sampler: DDIMScheduler,
                timesteps: list[int], noise: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
    """DDIM from `noise` through `timesteps` (normalised actions out): the UNet blocks' modulations for every step
    at once, as they do not depend on the actions being denoised, then a denoising pass and a DDIM step each."""
    n, steps = cond.shape[0], torch.tensor(timesteps, device=cond.device)
    films = [f.view(len(timesteps), n, -1) for f in modulations(steps.repeat_interleave(n),
                                                                 cond.repeat(len(timesteps), 1))]
    x = noise
    for k, t in enumerate(timesteps):
        x = sampler.step(denoise(x, [f[k] for f in films]), t, x).prev_sample  # type: ignore[attr-defined]
    return x
