"""Functional recognition, the paper's binary classifier Phi(R_m, action, role, category) -> bool.

`rules` (default): a region is accepted when most of its points carry the geometric signature of the part
that serves (action, role) (parts.py), taking the first such part the object has. `vlm`: an OpenAI-compatible
chat-completions request per region, with an image of the object and the region highlighted, and a yes/no
question.
"""

from __future__ import annotations

import base64
import io
from dataclasses import dataclass

import numpy as np
from pydantic_settings import SettingsConfigDict

from funcanon.align.parts import role_parts
from funcanon.align.render import project
from funcanon.align.surface import Surface
from funcanon.chat import ChatClient, ChatSettings

CLASSIFIERS = ("rules", "vlm")
ACCEPT_FRACTION = 0.5


@dataclass
class Recognition:
    accepted: list[int]  # region ids
    part: str | None  # the part that served (rules), None when the VLM decided
    region_parts: dict[int, str | None]


def recognise_rules(regions: np.ndarray, masks: dict[str, np.ndarray], action: str, role: str) -> Recognition:
    """Accept the regions whose points mostly show (`parts.part_masks`) the first available part for
    (action, role)."""
    ids = np.unique(regions)
    region_parts: dict[int, str | None] = {}
    for m in ids:
        sel = regions == m
        fracs = {p: float(mask[sel].mean()) for p, mask in masks.items()}
        best = max(fracs, key=lambda p: fracs[p])
        region_parts[int(m)] = best if fracs[best] >= ACCEPT_FRACTION else None
    for part in role_parts(action, role):
        accepted = [int(m) for m in ids if masks[part][regions == m].mean() >= ACCEPT_FRACTION]
        if accepted:
            return Recognition(accepted, part, region_parts)
    return Recognition([], None, region_parts)


class VLMSettings(ChatSettings):
    """FUNCANON_VLM_BASE_URL, FUNCANON_VLM_MODEL, FUNCANON_VLM_API_KEY, ..."""

    model_config = SettingsConfigDict(env_prefix="FUNCANON_VLM_")


ROLE_WORDS = {"active": "the part through which the object acts", "passive": "the part that receives the action"}


def question(action: str, role: str, category: str | None) -> str:
    """The yes/no question of the paper's classifier for one region."""
    obj = category or "object"
    return (f"The image shows a {obj} with one region highlighted in red. Is the highlighted region functionally "
            f"relevant to performing the action '{action}' with the {obj} in the {role} role "
            f"({ROLE_WORDS.get(role, role)})? Answer yes or no.")


def highlight_png(s: Surface, mask: np.ndarray) -> bytes:
    """A PNG of the view that sees the region best, its points painted red."""
    from PIL import Image

    k = int(np.argmax(s.visible[mask].sum(axis=0)))
    view = s.views[k]
    img = view.rgb.copy()
    sel = mask & s.visible[:, k]
    uv, _, _ = project(s.points[sel], view)
    for du in (-1, 0, 1):
        for dv in (-1, 0, 1):
            u = np.clip(uv[:, 0] + du, 0, img.shape[1] - 1)
            v = np.clip(uv[:, 1] + dv, 0, img.shape[0] - 1)
            img[v, u] = (220, 30, 30)
    buf = io.BytesIO()
    Image.fromarray(img).save(buf, format="PNG")
    return buf.getvalue()


def recognise_vlm(s: Surface, regions: np.ndarray, action: str, role: str, category: str | None,
                  settings: VLMSettings | None = None) -> Recognition:
    """Ask the VLM about every region; raises funcanon.chat.ChatUnavailable when it cannot be reached."""
    role_parts(action, role)  # the same (verb, role) check as the rules
    accepted = []
    with ChatClient(settings or VLMSettings(), "FUNCANON_VLM_BASE_URL") as client:
        for m in np.unique(regions):
            png = base64.b64encode(highlight_png(s, regions == m)).decode()
            reply = client.chat([{"role": "user", "content": [
                {"type": "text", "text": question(action, role, category)},
                {"type": "image_url", "image_url": {"url": f"data:image/png;base64,{png}"}},
            ]}], max_tokens=5)
            if reply.strip().lower().lstrip("\"'*").startswith("yes"):
                accepted.append(int(m))
    return Recognition(accepted, None, {})
