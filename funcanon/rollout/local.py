"""The step machine's policy in process: a FuncDiffuser with its inputs prepared (each object perceived as the
training data perceived it, the verb embedded) and one seeded sampler for the episode."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch

from funcanon.objects.families import ProceduralObject
from funcanon.policy.chunking import ActionChunk
from funcanon.policy.model import FuncDiffuser, Observation
from funcanon.policy.perception import gripper_cloud, perceive
from funcanon.policy.verbs import verb_embedding
from funcanon.rollout.steps import StepFrames
from funcanon.schemas import GRIPPER, AVOStep


class LocalSession:
    """One step: the clouds of actor and object in their frames, and a chunk per observation."""

    def __init__(self, policy: LocalPolicy, step: AVOStep) -> None:
        cfg = policy.model.config
        obj = policy.objects[step.object]
        actor = None if step.actor == GRIPPER else policy.objects[step.actor]
        a = None if actor is None else perceive(actor.mesh, actor.category, step.action, "active", policy.variant,
                                                cfg.n_points)
        o = perceive(obj.mesh, obj.category, step.action, "passive", policy.variant, cfg.n_points)
        self.policy, self.verb = policy, step.action
        self.frames = StepFrames(o.frame.matrix, o.frame.symmetric, None if a is None else a.frame.matrix)
        self.actor_cloud = gripper_cloud(cfg.n_points) if a is None else a.cloud
        self.object_cloud = o.cloud

    def chunk(self, poses: np.ndarray, attempt: int, k: int) -> ActionChunk:
        """The episode's sampler draws the noise in turn (the same episode seed, the same chunks)."""
        return self.policy.sample(poses, self.actor_cloud, self.object_cloud, self.verb)

    def end_attempt(self) -> None:
        pass

    def close(self, failed: bool) -> None:
        pass


class LocalPolicy:
    """`objects`: the scene's, by the names the plan gives them; `variant`: the frames the policy was trained in."""

    def __init__(self, model: FuncDiffuser, objects: Mapping[str, ProceduralObject], variant: str = "functional",
                 seed: int = 0) -> None:
        self.model, self.objects, self.variant = model, objects, variant
        self.device = next(model.parameters()).device
        self.generator = torch.Generator(device=self.device).manual_seed(seed)

    def open(self, step: AVOStep) -> LocalSession:
        return LocalSession(self, step)

    def sample(self, poses: np.ndarray, actor_cloud: np.ndarray, object_cloud: np.ndarray, verb: str) -> ActionChunk:
        t = lambda a: torch.as_tensor(a, dtype=torch.float32, device=self.device)[None]  # noqa: E731
        obs = Observation(t(poses), t(actor_cloud), t(object_cloud), t(verb_embedding(verb)))
        return ActionChunk.from_array(self.model.sample(obs, generator=self.generator)[0].cpu().numpy())
