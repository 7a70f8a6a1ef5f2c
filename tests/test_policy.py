"""FuncDiffuser's parts on small inputs: set abstraction, the UNet, the normaliser, sampling, learning, and
checkpoints (resume, determinism, refusals)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
import torch

from funcanon.geometry import from_rot6d, matrix, rot6d
from funcanon.policy.checkpoint import FORMAT, CheckpointError, load_policy
from funcanon.policy.compiled import frozen_policy
from funcanon.policy.config import ACTION_DIM, PolicyConfig
from funcanon.policy.dataset import PolicyDataset, Step, load_steps, perturb, symmetric_yaw
from funcanon.policy.encoders import PointCloudEncoder, ball_query, farthest_point_sample
from funcanon.policy.model import FuncDiffuser, Normalizer, Observation
from funcanon.policy.train import fit_normalizers
from funcanon.policy.unet import ConditionalUnet1D, Im2colConv1d, with_im2col_convs

SMALL = PolicyConfig(n_points=64, down_dims=(32, 64), cloud_features=32, pose_features=32, verb_features=16,
                     batch_size=16)


def _obs(b: int, n: int = 64) -> Observation:
    g = torch.Generator().manual_seed(0)
    return Observation(torch.randn(b, 2, 9, generator=g), torch.randn(b, n, 4, generator=g) * 0.05,
                       torch.randn(b, n, 4, generator=g) * 0.05, torch.randn(b, 384, generator=g))


def test_farthest_point_sampling_spreads_and_ball_query_stays_in_the_ball() -> None:
    xyz = torch.tensor([[[0.0, 0, 0], [0.001, 0, 0], [1.0, 0, 0], [0.0, 1.0, 0], [0.002, 0, 0]]])
    idx = farthest_point_sample(xyz, 3)
    assert sorted(idx[0].tolist()) == [0, 2, 3]  # the three corners, not the cluster
    nbrs = ball_query(xyz, xyz[:, :1], radius=0.01, k=4)
    assert set(nbrs[0, 0].tolist()) == {0, 1, 4}  # the far points are replaced by the nearest one


def test_encoder_sees_where_the_functional_points_are() -> None:
    enc = PointCloudEncoder(32)
    pts = torch.rand(1, 128, 4) * 0.1
    pts[..., 3] = 0.0
    marked = pts.clone()
    marked[0, :20, 3] = 1.0
    assert enc(pts).shape == (1, 32)
    assert not torch.allclose(enc(pts), enc(marked))


def test_encoder_remembers_each_clouds_grouping_and_gives_the_same_features() -> None:
    torch.manual_seed(0)
    enc = PointCloudEncoder(32)
    pts = torch.rand(3, 128, 4) * 0.1
    first = enc(pts)
    assert len(enc.groupings.entries) == 3
    again = enc(pts[[2, 0]])
    assert torch.allclose(again, first[[2, 0]]) and len(enc.groupings.entries) == 3  # nothing grouped anew
    enc.groupings.clear()
    assert torch.allclose(enc(pts), first)


def test_unet_keeps_the_shape_and_listens_to_the_condition() -> None:
    unet = ConditionalUnet1D(ACTION_DIM, 24, (32, 64, 96), kernel=5, step_features=16)
    x = torch.randn(3, 16, ACTION_DIM)
    steps = torch.tensor([0, 5, 9])
    a = unet(x, steps, torch.zeros(3, 24))
    assert a.shape == x.shape
    assert not torch.allclose(a, unet(x, steps, torch.ones(3, 24)))


@pytest.mark.parametrize("kernel, stride, padding, bias", [(5, 1, 2, True), (3, 2, 1, True), (1, 1, 0, False),
                                                         (4, 1, 0, True)])
def test_an_im2col_convolution_answers_as_the_conv1d_it_was_made_from(kernel: int, stride: int, padding: int,
                                                                     bias: bool) -> None:
    torch.manual_seed(0)
    conv = torch.nn.Conv1d(6, 10, kernel, stride=stride, padding=padding, bias=bias)
    for batch, length in ((1, 16), (5, 8), (2, 7)):
        x = torch.randn(batch, 6, length)
        assert torch.allclose(Im2colConv1d(conv)(x), conv(x), atol=1e-5)


def test_im2col_convolutions_refuse_what_they_do_not_compute_and_leave_the_trained_unet_alone() -> None:
    with pytest.raises(ValueError, match="dilation"):
        Im2colConv1d(torch.nn.Conv1d(4, 4, 3, dilation=2))
    unet = ConditionalUnet1D(ACTION_DIM, 24, (32, 64, 96), kernel=5, step_features=16).eval()
    fast = with_im2col_convs(unet)
    assert not any(isinstance(m, torch.nn.Conv1d) for m in fast.modules())
    assert any(isinstance(m, torch.nn.Conv1d) for m in unet.modules())  # a copy: training goes on with the original
    x, steps, cond = torch.randn(3, 16, ACTION_DIM), torch.tensor([0, 5, 9]), torch.randn(3, 24)
    assert torch.allclose(fast(x, steps, cond), unet(x, steps, cond), atol=1e-5)


def test_normalizer_round_trip_and_constant_dimensions() -> None:
    x = torch.tensor([[0.0, 5.0], [2.0, 5.0], [1.0, 5.0]])
    n = Normalizer(2).fit(x)
    y = n(x)
    assert torch.allclose(y[:, 0], torch.tensor([-1.0, 1.0, 0.0])) and torch.allclose(y[:, 1], torch.zeros(3))
    assert torch.allclose(n.inverse(y), x)


def test_settings_change_the_configuration_and_bad_ones_say_why() -> None:
    config = PolicyConfig().with_settings(["pose_noise_m=0.005", "down_dims = 64,128", "batch_size=32"])
    assert (config.pose_noise_m, config.down_dims, config.batch_size) == (0.005, (64, 128), 32)
    assert config.horizon == PolicyConfig().horizon  # the rest stays at its default
    for bad, why in [("wings=2", "not a setting"), ("pose_noise_m", "not a setting"),
                     ("symmetric_yaw=world", "not a setting"), ("horizon=many", "whole number"),
                     ("down_dims=60", "multiple of 8"), ("kernel_size=4", "odd"), ("n_points=10", "64-448"),
                     ("lr=-1", "negative"), ("n_action_steps=17", "exceed horizon"), ("obs_horizon=0", "at least 1"),
                     ("prediction_type=v", "sample or epsilon"), ("horizon=6", "divisible by 4")]:
        with pytest.raises(ValueError, match=why):
            PolicyConfig().with_settings([bad])


def test_the_point_limits_are_the_encoders_and_the_grippers() -> None:
    from funcanon.policy.config import MAX_POINTS, MIN_POINTS
    from funcanon.policy.perception import GRIPPER_CLOUD

    assert len(GRIPPER_CLOUD) == MAX_POINTS and PointCloudEncoder(32).sa1.m == MIN_POINTS


def test_sampling_gives_chunks_and_training_lowers_the_loss() -> None:
    torch.manual_seed(0)
    model = FuncDiffuser(SMALL)
    obs = _obs(16)
    target = torch.linspace(-1, 1, 16)[None, :, None].repeat(16, 1, ACTION_DIM)
    model.action_normalizer.fit(target)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
    losses = []
    for _ in range(60):
        loss = model.loss(obs, target)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert np.mean(losses[-10:]) < 0.5 * np.mean(losses[:10])
    model.eval()
    chunk = model.sample(Observation(obs.poses[:2], obs.actor_points[:2], obs.object_points[:2], obs.verb[:2]))
    assert chunk.shape == (2, SMALL.horizon, ACTION_DIM) and torch.isfinite(chunk).all()


def test_sampling_encodes_each_cloud_once_and_forgets_it_when_the_weights_change() -> None:
    torch.manual_seed(0)
    model = FuncDiffuser(SMALL).eval()
    calls: list[int] = []
    model.actor_encoder.register_forward_hook(lambda _m, args, _out: calls.append(len(args[0])))
    obs = _obs(4)
    noise = torch.randn(4, SMALL.horizon, ACTION_DIM)
    first = model.sample(obs, noise=noise)
    again = model.sample(obs, noise=noise)
    assert calls == [4] and torch.equal(first, again)  # the second chunk reused the features
    model.load_state_dict(model.state_dict())
    model.sample(obs, noise=noise)
    assert calls == [4, 4]  # loading weights emptied the cache
    model.train()
    model.sample(obs, noise=noise)
    model.sample(obs, noise=noise)
    assert calls == [4, 4, 4, 4]  # in training mode nothing is cached


def test_rot6d_round_trip() -> None:
    from scipy.spatial.transform import Rotation

    m = matrix(np.array([0.1, -0.2, 0.3]), Rotation.from_euler("xyz", [0.3, -1.0, 2.0]).as_quat())
    assert np.allclose(from_rot6d(rot6d(m[None]))[0], m)


def test_dataset_windows_pad_at_both_ends_and_noise_stays_small() -> None:
    n = 5
    rel = rot6d(np.stack([matrix(np.array([0.1 * k, 0, 0]), np.array([0, 0, 0, 1.0])) for k in range(n)]))
    step = Step("pour", rel.astype(np.float32), np.c_[np.ones(n), np.linspace(0, 1, n)].astype(np.float32),
                np.zeros((64, 4), np.float32), np.zeros((64, 4), np.float32))
    ds = PolicyDataset([step], SMALL, augment=False)
    poses, actions = ds.window(0, 0)
    assert np.allclose(poses[:, 0], [0.0, 0.0])  # the first frame, twice
    assert np.allclose(actions[:4, 0], [0.1, 0.2, 0.3, 0.4]) and np.allclose(actions[4:, 0], 0.4)
    assert actions.shape == (SMALL.horizon, ACTION_DIM)
    noisy = perturb(poses, np.random.default_rng(0), 0.001, 5.0)
    assert np.abs(noisy[:, :3] - poses[:, :3]).max() < 0.01
    cols = noisy[:, 3:6]
    assert np.allclose(np.linalg.norm(cols, axis=1), 1.0) and not np.allclose(cols, poses[:, 3:6])


def test_windows_whose_future_runs_through_a_push_are_left_out() -> None:
    n, h = 40, SMALL.horizon
    rel = rot6d(np.stack([matrix(np.array([0.01 * k, 0, 0]), np.array([0, 0, 0, 1.0])) for k in range(n)]))
    pushed = np.zeros(n, bool)
    pushed[20:23] = True
    step = Step("pour", rel.astype(np.float32), np.zeros((n, 2), np.float32), np.zeros((64, 4), np.float32),
                np.zeros((64, 4), np.float32), pushed=pushed)
    starts = PolicyDataset([step], SMALL, augment=False).starts(step)
    # before the push, every window whose next `horizon` frames reach it is out; from its last frame on, in
    assert starts.tolist() == [*range(0, 20 - h), *range(22, n)]
    ds = PolicyDataset([step, Step("pour", rel.astype(np.float32), np.zeros((n, 2), np.float32),
                                   np.zeros((64, 4), np.float32), np.zeros((64, 4), np.float32))], SMALL)
    assert len(ds) == len(starts) + n  # a step never pushed keeps every window


def test_checkpoints_refuse_what_they_cannot_load(tmp_path: Path) -> None:
    with pytest.raises(CheckpointError, match="no checkpoint"):
        load_policy(tmp_path / "missing.pt")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="not a policy checkpoint"):
        load_policy(junk)
    other = tmp_path / "other.pt"
    torch.save({"format": "something-else"}, other)
    with pytest.raises(CheckpointError, match=FORMAT):
        load_policy(other)
    wrong = tmp_path / "wrong.pt"
    torch.save({"format": FORMAT, "config": SMALL.to_dict(),
                "state_dict": FuncDiffuser(PolicyConfig()).state_dict()}, wrong)
    with pytest.raises(CheckpointError, match="does not fit"):
        load_policy(wrong)


class _Runs:
    """What a hostile checkpoint would pickle: unpickling it would run code."""

    def __reduce__(self) -> tuple[object, tuple[str]]:
        return (print, ("unpickled",))


def test_a_checkpoint_is_never_unpickled(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """torch.load with weights_only: a file that holds an object (code that would run on load) is refused, and
    nothing of it runs."""
    hostile = tmp_path / "hostile.pt"
    torch.save({"format": FORMAT, "config": SMALL.to_dict(), "state_dict": {}, "run": _Runs()}, hostile)
    with pytest.raises(CheckpointError, match="not a policy checkpoint"):
        load_policy(hostile)
    assert "unpickled" not in capsys.readouterr().out


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from funcanon.datagen import Settings, generate

    out = tmp_path_factory.mktemp("data")
    generate(Settings(["put_in"], base_demos=1, per_demo=0, split="train", frames="functional", monolithic=False,
                      seed=0), out, workers=1)
    return out


def test_the_train_command_trains_with_the_settings_given(tiny_data: Path, tmp_path: Path) -> None:
    import subprocess
    import sys

    cli = Path(sys.executable).with_name("funcanon")
    p = subprocess.run([str(cli), "train", "--data", str(tiny_data), "--out", str(tmp_path / "ckpt"), "--steps", "2",
                        "--set", "batch_size=4", "--set", "down_dims=32,64", "--set", "n_points=64"],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    run = json.loads((tmp_path / "ckpt" / "train.json").read_text())
    assert run["steps"] == 2 and run["config"]["batch_size"] == 4 and run["config"]["down_dims"] == [32, 64]
    assert load_policy(tmp_path / "ckpt" / "model.pt").config.n_points == 64


def test_the_steps_read_the_same_whatever_order_the_workers_finished_the_jobs_in(tmp_path: Path) -> None:
    import shutil

    from funcanon.datagen import Settings, generate

    data = tmp_path / "data"
    generate(Settings(["put_in"], 1, 1, "train", "functional", False, 0), data, workers=1)
    shutil.copytree(data, tmp_path / "again")
    index = json.loads((tmp_path / "again" / "index.json").read_text())
    assert len([e for e in index["jobs"].values() if e["file"]]) >= 2
    index["jobs"] = dict(reversed(list(index["jobs"].items())))  # as a second making of it may have finished them
    (tmp_path / "again" / "index.json").write_text(json.dumps(index))
    a, b = load_steps(data, SMALL.n_points), load_steps(tmp_path / "again", SMALL.n_points)
    assert [s.verb for s in a] == [s.verb for s in b] and len(a) >= 4
    assert all(np.array_equal(x.relative, y.relative) for x, y in zip(a, b, strict=True))


def test_training_is_deterministic_and_resumes_to_the_same_weights(tiny_data: Path, tmp_path: Path) -> None:
    from funcanon.policy.train import train

    straight = train(tiny_data, tmp_path / "a", steps=6, seed=3, config=SMALL, checkpoint_every=3)

    def interrupt(step: int, total: int, loss: float) -> None:
        if step == 4:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(tiny_data, tmp_path / "b", steps=6, seed=3, config=SMALL, checkpoint_every=3, progress=interrupt)
    resumed = train(tiny_data, tmp_path / "b", steps=6, seed=3, config=SMALL, checkpoint_every=3)
    a, b = torch.load(straight)["state_dict"], torch.load(resumed)["state_dict"]
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert (tmp_path / "a" / "loss.png").stat().st_size > 1000
    model = load_policy(straight)
    assert model.config.down_dims == SMALL.down_dims
    assert model.config.symmetric_yaw == "world"  # the data set is of format 6: a bowl's frame at world heading 0


def test_training_on_two_data_sets_takes_the_windows_of_both(tiny_data: Path, tmp_path: Path) -> None:
    from funcanon.policy.train import train

    train(tiny_data, tmp_path / "one", steps=1, seed=0, config=SMALL)
    train([tiny_data, tiny_data], tmp_path / "two", steps=1, seed=0, config=SMALL)
    one, two = (json.loads((tmp_path / d / "train.json").read_text()) for d in ("one", "two"))
    assert one["data"] == str(tiny_data) and two["data"] == [str(tiny_data)] * 2
    assert two["samples"] == 2 * one["samples"]


def test_the_checkpoint_reads_symmetric_frames_as_its_data_did(tmp_path: Path) -> None:
    for version, reading in ((5, "body"), (6, "world")):
        (tmp_path / "index.json").write_text(json.dumps({"settings": {"format_version": version}, "jobs": {}}))
        assert symmetric_yaw(tmp_path) == reading
    assert PolicyConfig.from_dict({}).symmetric_yaw == "body"  # a checkpoint from before the setting


def test_a_frozen_policy_is_made_once_per_version_of_its_checkpoint(tiny_data: Path, tmp_path: Path) -> None:
    from funcanon.policy.train import train

    ckpt = train(tiny_data, tmp_path, steps=2, seed=0, config=SMALL)
    first = frozen_policy(ckpt)
    assert first._frozen_unet is not None and frozen_policy(ckpt) is first
    stat = ckpt.stat()
    os.utime(ckpt, ns=(stat.st_atime_ns, stat.st_mtime_ns + 10**9))  # trained again: a new version of the file
    assert frozen_policy(ckpt) is not first


def test_policy_fit_compares_sampled_chunks_with_the_recorded_ones(tiny_data: Path) -> None:
    from bench.policy_fit import fit

    torch.manual_seed(0)
    model = FuncDiffuser(SMALL).eval()
    steps = load_steps(tiny_data, SMALL.n_points)
    fit_normalizers(model, PolicyDataset(steps, SMALL, augment=False))
    result = fit(model, tiny_data, windows=8)
    assert set(result) == {"grasp", "place"}
    for verb, row in result.items():
        assert row["windows"] == min(8, sum(len(s.relative) for s in steps if s.verb == verb))
        assert row["position_mm_p50"] > 0 and row["hold_still_mm_p50"] > 0 and 0 <= row["gripper_wrong"] <= 1
        assert 0 < row["rotation_deg_p50"] <= 180 and 0 <= row["hold_still_deg_p50"] <= 180
    # an untrained policy samples noise: further from the recorded chunk than holding still
    assert result["grasp"]["position_mm_p50"] > result["grasp"]["hold_still_mm_p50"]
    assert result["grasp"]["first_pose_mm_p50"] > result["grasp"]["hold_still_first_mm_p50"] >= 0
    # per pairing: a row for each verb, actor and object the data set recorded, with the steps it holds
    pairings = {f"{s.verb} {s.actor_category} -> {s.object_category}" for s in steps}
    assert all(s.actor_category and s.object_category for s in steps)
    by_pairing = fit(model, tiny_data, windows=8, by="pairing")
    assert set(by_pairing) == pairings and {r.split()[0] for r in by_pairing} == {"grasp", "place"}
    assert sum(r["steps"] for r in by_pairing.values()) == len(steps)


