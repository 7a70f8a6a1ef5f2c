"""The pluggable backends: DINOv2 features (a tiny random model saved and loaded through the real loader)
and the VLM classifier (the real client against a chat-completions server on loopback)."""

from __future__ import annotations

import base64
from pathlib import Path

import numpy as np
import pytest

from funcanon.align import AlignError, align_detailed
from funcanon.align.features import Dinov2Extractor, FeatureError
from funcanon.align.recognition import VLMSettings
from funcanon.objects import make_object, normalize
from tests.chat_server import ChatServer


@pytest.fixture(scope="module")
def tiny_dinov2(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from transformers import Dinov2Config, Dinov2Model

    path = tmp_path_factory.mktemp("dinov2")
    cfg = Dinov2Config(hidden_size=32, num_hidden_layers=1, num_attention_heads=2, intermediate_size=64,
                       image_size=56, patch_size=14)
    Dinov2Model(cfg).save_pretrained(path)
    return path


def test_dinov2_features_through_the_local_loader(tiny_dinov2: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("FUNCANON_DINOV2_PATH", str(tiny_dinov2))
    mesh = normalize(make_object("mug", 0).mesh.copy(), "dino-mug")
    a = align_detailed(mesh, "grasp", "passive", features="dinov2", n_points=800)
    assert a.frame.features == "dinov2" and len(a.frame.regions) > 1
    feats = Dinov2Extractor(str(tiny_dinov2))(a.surface)
    assert feats.shape[0] == len(a.surface.points) and np.isfinite(feats).all()
    # the lifted part differs between points: real per-pixel features, not a constant
    assert feats[:, 3:].std(axis=0).max() > 0.1


def test_dinov2_without_weights_is_a_clear_error(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.delenv("FUNCANON_DINOV2_PATH", raising=False)
    with pytest.raises(FeatureError, match="FUNCANON_DINOV2_PATH"):
        Dinov2Extractor()
    monkeypatch.setenv("FUNCANON_DINOV2_PATH", str(tmp_path / "missing"))
    with pytest.raises(AlignError, match="not a folder"):
        align_detailed(normalize(make_object("cup", 0).mesh.copy(), "c"), "grasp", "passive", features="dinov2")


def test_vlm_classifier_asks_one_yes_no_question_per_region() -> None:
    srv = ChatServer([(200, "yes"), (200, "No.")])
    try:
        mesh = normalize(make_object("mug", 1).mesh.copy(), "vlm-mug")
        a = align_detailed(mesh, "grasp", "passive", "mug", classifier="vlm", n_regions=6,
                           vlm_settings=srv.settings(VLMSettings))
    finally:
        srv.close()
    assert len(srv.requests) == 6  # one question per region
    content = srv.requests[0]["body"]["messages"][0]["content"]
    assert "mug" in content[0]["text"] and "grasp" in content[0]["text"] and "yes or no" in content[0]["text"]
    url = content[1]["image_url"]["url"]
    assert url.startswith("data:image/png;base64,")
    assert base64.b64decode(url.split(",", 1)[1])[:8] == b"\x89PNG\r\n\x1a\n"
    assert [r.functional for r in a.frame.regions].count(True) == 1  # only the first region got "yes"


def test_vlm_unreachable_is_reported() -> None:
    from funcanon.chat import ChatUnavailable

    with pytest.raises(ChatUnavailable, match="FUNCANON_VLM_BASE_URL"):
        align_detailed(normalize(make_object("cup", 0).mesh.copy(), "c2"), "grasp", "passive", classifier="vlm",
                       vlm_settings=VLMSettings(base_url=None))
