"""The ahead-of-time compiled sampling loop (`funcanon compile`): one compile of a tiny checkpoint through the
CLI (its two packages), then the packages against the model they came from, the cache's keys, and the refusals."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path
from typing import Any

import pytest
import torch

from funcanon.policy.checkpoint import load_policy, save_policy
from funcanon.policy.compiled import (
    BATCH_LADDER,
    KINDS,
    MAX_BATCH,
    CompileError,
    attach_compiled,
    frozen_policy,
    load_compiled,
    package_paths,
    padded,
)
from funcanon.policy.config import ACTION_DIM, PolicyConfig
from funcanon.policy.model import FuncDiffuser, Observation

# small, and one DDIM step: a compile's time is mostly the C++ compiler's, and grows with the passes unrolled (the
# steps' chaining is `ddim_sample`'s, which the eager model shares; `funcanon compile` checks every package it makes)
TINY = PolicyConfig(n_points=64, down_dims=(16, 32), cloud_features=16, pose_features=16, verb_features=8, horizon=8,
                    n_action_steps=4, kernel_size=3, diffusion_step_features=8, inference_steps=1)
CLI = Path(sys.executable).with_name("funcanon")


def _obs(b: int) -> Observation:
    g = torch.Generator().manual_seed(1)
    return Observation(torch.randn(b, 2, 9, generator=g), torch.randn(b, 64, 4, generator=g) * 0.05,
                       torch.randn(b, 64, 4, generator=g) * 0.05, torch.randn(b, 384, generator=g))


@pytest.fixture(scope="module")
def compiled(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, dict[str, Any]]:
    """(checkpoint, cache directory, the CLI's report) of one compile."""
    root = tmp_path_factory.mktemp("compiled")
    torch.manual_seed(0)
    model = FuncDiffuser(TINY).eval()
    torch.nn.init.normal_(model.action_normalizer.high, 1.0, 0.1)  # a normaliser that is not the identity
    ckpt = save_policy(model, root / "model.pt")
    cache = root / "cache"
    p = subprocess.run([str(CLI), "compile", "--ckpt", str(ckpt), "--cache-dir", str(cache), "--json"],
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    return ckpt, cache, json.loads(p.stdout)


def test_the_compiled_loop_samples_what_the_model_samples(compiled: tuple[Path, Path, dict[str, Any]]) -> None:
    ckpt, cache, report = compiled
    assert [p["kind"] for p in report["packages"]] == list(KINDS)
    for p in report["packages"]:
        assert p["package"] == str(package_paths(ckpt, cache)[p["kind"]]) and Path(p["package"]).is_file()
        assert p["max_abs_diff"] < 1e-4
        with zipfile.ZipFile(p["package"]) as z:  # the weights beside the library, not inside it (less memory)
            assert any(n.endswith("_weights.blob") for n in z.namelist())
    eager = load_policy(ckpt)
    fast = load_policy(ckpt)
    assert attach_compiled(fast, ckpt, cache) == list(KINDS)
    used: list[int] = []
    for k, (low, high, runner) in enumerate(fast._compiled):  # spy on which package answers
        fast._compiled[k] = (low, high, lambda x, c, r=runner, n=low: used.append(n) or r(x, c))
    for b in (1, 3, 7):  # the single package, the batched one at a batch it was not traced at, and one padded
        obs, noise = _obs(b), torch.randn(b, TINY.horizon, ACTION_DIM, generator=torch.Generator().manual_seed(b))
        expected = eager.sample(obs, noise=noise)
        torch.testing.assert_close(fast.sample(obs, noise=noise), expected, atol=1e-4, rtol=1e-4)
        assert not torch.allclose(fast.sample(obs, noise=noise + 0.5), expected, atol=1e-3)  # it listens to noise
    assert used == [1, 1, 2, 2, 2, 2]
    big = MAX_BATCH + 1  # past the batched package's largest batch (which it refuses) the eager UNet samples
    assert fast.sample(_obs(big), noise=torch.zeros(big, TINY.horizon, ACTION_DIM)).shape[0] == big
    assert len(used) == 6
    fast.load_state_dict(fast.state_dict())
    assert fast._compiled == []  # new weights: the packages are not theirs


def test_a_package_is_found_only_for_the_same_checkpoint_bytes(compiled: tuple[Path, Path, dict[str, Any]],
                                                               tmp_path: Path,
                                                               monkeypatch: pytest.MonkeyPatch) -> None:
    ckpt, cache, _ = compiled
    other = FuncDiffuser(TINY).eval()
    retrained = save_policy(other, tmp_path / "model.pt")
    assert package_paths(retrained, cache)["single"] != package_paths(ckpt, cache)["single"]
    assert not attach_compiled(load_policy(retrained), retrained, cache)  # nothing compiled for these weights
    monkeypatch.setenv("FUNCANON_COMPILED_DIR", str(cache))
    assert package_paths(ckpt)["batched"] == package_paths(ckpt, cache)["batched"]
    served = frozen_policy(ckpt)  # what eval and the benches sample with
    assert served.compiled and len(served._compiled) == 2 and served._frozen_unet is not None


def test_a_broken_package_is_refused_and_the_model_samples_without_it(tmp_path: Path) -> None:
    model = FuncDiffuser(TINY).eval()
    ckpt = save_policy(model, tmp_path / "model.pt")
    broken = package_paths(ckpt, tmp_path)["single"]
    broken.write_bytes(b"not a package")
    with pytest.raises(CompileError, match="not a compiled sampler"):
        load_compiled(broken)
    assert attach_compiled(model, ckpt, tmp_path) == [] and model._compiled == []
    assert model.sample(_obs(1), noise=torch.zeros(1, TINY.horizon, ACTION_DIM)).shape == (1, TINY.horizon,
                                                                                           ACTION_DIM)


def test_the_batched_package_meets_only_the_ladders_batch_sizes() -> None:
    seen: list[int] = []

    def rowwise(noise: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:  # a runner whose rows are their own
        seen.append(len(cond))
        return noise * cond[:, :1, None] + 1

    run = padded(rowwise)
    for n in (2, 3, 5, 12, 13, 64, 65, MAX_BATCH):
        noise, cond = torch.randn(n, 8, ACTION_DIM), torch.randn(n, 4)
        torch.testing.assert_close(run(noise, cond), rowwise(noise, cond), rtol=0, atol=0)
    assert seen[0::2] == [2, 3, 5, 12, 16, 64, 80, MAX_BATCH] and set(seen[0::2]) <= set(BATCH_LADDER)
    assert list(BATCH_LADDER) == sorted(BATCH_LADDER) and BATCH_LADDER[0] == KINDS["batched"][0]
    assert BATCH_LADDER[-1] == KINDS["batched"][1]


def test_a_model_samples_the_batched_package_padded_and_the_single_one_as_it_is(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import funcanon.policy.compiled as compiled_module

    model = FuncDiffuser(TINY).eval()
    ckpt = save_policy(model, tmp_path / "model.pt")
    for path in compiled_module.package_paths(ckpt, tmp_path).values():
        path.write_bytes(b"a package")
    seen: list[tuple[str, int]] = []

    def recorder(path: Path) -> compiled_module.Runner:  # a package that says which kind it is and the batch it met
        kind = path.stem.rsplit("-")[-1]
        return lambda x, c: seen.append((kind, len(c))) or x

    monkeypatch.setattr(compiled_module, "load_compiled", recorder)
    assert attach_compiled(model, ckpt, tmp_path) == list(KINDS)
    for n in (1, 7, 8):
        assert model.denoise_chunks(torch.zeros(n, TINY.horizon, ACTION_DIM), torch.zeros(n, model.cond_dim)
                                    ).shape == (n, TINY.horizon, ACTION_DIM)
    assert seen == [("single", 1), ("batched", 8), ("batched", 8)]


def test_the_compile_command_refuses_a_missing_or_foreign_checkpoint(tmp_path: Path) -> None:
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    for ckpt, says in ((tmp_path / "missing.pt", "no checkpoint"), (junk, "not a policy checkpoint")):
        p = subprocess.run([str(CLI), "compile", "--ckpt", str(ckpt), "--cache-dir", str(tmp_path)],
                           capture_output=True, text=True, timeout=120)
        assert p.returncode == 2 and says in p.stderr and "Traceback" not in p.stderr


def test_a_policy_worker_samples_through_the_packages_and_can_be_told_not_to(
        compiled: tuple[Path, Path, dict[str, Any]], monkeypatch: pytest.MonkeyPatch) -> None:
    from services.common.cache import ByteStore
    from services.policy.settings import PolicySettings
    from services.policy.worker import build_policy

    ckpt, cache, _ = compiled
    monkeypatch.setenv("FUNCANON_COMPILED_DIR", str(cache))
    store = ByteStore(os.environ.get("REDIS_URL", "redis://127.0.0.1:6379/0"))
    threads = torch.get_num_threads()  # a worker sets its own; give the rest of the run its threads back
    try:
        served = build_policy(PolicySettings(ckpt=ckpt), store)
        plain = build_policy(PolicySettings(ckpt=ckpt, compiled=False), store)
        wide = build_policy(PolicySettings(ckpt=ckpt, max_batch=MAX_BATCH + 1), store)
    finally:
        torch.set_num_threads(threads)
    assert [(low, high) for low, high, _ in served.model._compiled] == list(KINDS.values())
    assert served.model._frozen_unet is None  # the packages serve every batch it can form: no frozen copy held
    assert not plain.model.compiled and plain.model._frozen_unet is not None
    assert wide.model.compiled and wide.model._frozen_unet is not None  # batches past the packages' are frozen
