"""Functional recognition, the paper's binary classifier Phi(R_m, action, role, category) -> bool.

`rules` (default): a region is accepted when most of its points carry the geometric signature of the part
that serves (action, role) (parts.py), taking the first such part the object has; a handle or a spout is one
piece, chosen among the candidates by the rules of choice.py. `vlm`: an OpenAI-compatible
chat-completions request per region, with an image of the object and the region highlighted, and a yes/no
question.
"""

from __future__ import annotations

import base64
import io
from dataclasses import dataclass, field

import numpy as np
from pydantic_settings import SettingsConfigDict

from funcanon.align.choice import FALLBACK_SURE, FALLBACK_UNSURE, SINGLE_PARTS, SURE, Candidate, candidates, choose
from funcanon.align.parts import role_parts
from funcanon.align.render import project
from funcanon.align.surface import Surface
from funcanon.chat import ChatClient, ChatSettings

CLASSIFIERS = ("rules", "vlm")
ACCEPT_FRACTION = 0.5
PART_SHARE = 0.25
VLM_CONFIDENCE = 0.5  # the VLM answers yes or no, with no probability: an even chance is all it says


@dataclass
class Recognition:
    """What recognition accepted (a mask over the surface points) and how sure it is.

    `found`: a part that DESIGN.md's table lets serve (verb, role) was recognised; `fallback`: that part, when it
    is not the table's first choice (a body grasped where no handle was found); `reasons`: why each region that was
    not accepted was not.
    """

    mask: np.ndarray  # (N,) bool over the surface points
    part: str | None  # the part that served (rules), None when the VLM decided
    region_parts: dict[int, str | None]
    confidence: float = 0.0
    fallback: str | None = None
    reasons: dict[int, str] = field(default_factory=dict)
    point: np.ndarray | None = None  # v_o, where the part fixes it (a lip's tip)

    @property
    def found(self) -> bool:
        return bool(self.mask.any())


def _mostly_in(regions: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """The regions that are mostly inside `mask`, as a mask over the points."""
    ids = [m for m in np.unique(regions) if mask[regions == m].mean() >= ACCEPT_FRACTION]
    return np.isin(regions, ids)


def _covering(regions: np.ndarray, accepted: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """The accepted regions and the part's points in every region that holds a good share of them (PART_SHARE): a
    part split across regions that each hold less than half of it (a can's recessed top) is then whole, and its
    mean the part's, not one side's."""
    shared = [m for m in np.unique(regions) if mask[regions == m].mean() >= PART_SHARE]
    return accepted | (mask & np.isin(regions, shared))


def recognise_rules(s: Surface, regions: np.ndarray, masks: dict[str, np.ndarray], action: str, role: str
                    ) -> Recognition:
    """Accept the regions whose points mostly show (`parts.part_masks`) the first available part for (action,
    role); a part that serves as one piece (a handle, a spout) is one candidate chosen by `choice.choose`, the
    others rejected with their reasons."""
    ids = np.unique(regions)
    region_parts: dict[int, str | None] = {}
    for m in ids:
        sel = regions == m
        fracs = {p: float(mask[sel].mean()) for p, mask in masks.items()}
        best = max(fracs, key=lambda p: fracs[p])
        region_parts[int(m)] = best if fracs[best] >= ACCEPT_FRACTION else None
    wanted = role_parts(action, role)
    rejected: list[Candidate] = []
    for i, part in enumerate(wanted):
        point = None
        if part in SINGLE_PARTS:
            pick = choose(candidates(s, part))
            rejected += pick.rejected
            if pick.chosen is None:
                continue
            accepted = _mostly_in(regions, pick.chosen.mask)
            if not accepted.any():  # a small piece (a lip) inside larger regions
                accepted = pick.chosen.mask
            point, confidence = pick.chosen.point, pick.confidence
        else:
            accepted = _mostly_in(regions, masks[part])
            if not accepted.any():
                continue
            accepted = _covering(regions, accepted, masks[part])
            confidence = SURE * float(masks[part][accepted].mean())
        if i > 0:  # a fallback: sure only when nothing on the object could have been the part it stands in for
            confidence *= FALLBACK_UNSURE if rejected else FALLBACK_SURE
        reasons = _reasons(regions, accepted, rejected, region_parts, part)
        return Recognition(accepted, part, region_parts, round(min(confidence, 1.0), 3),
                           part if i > 0 else None, reasons, point)
    none = np.zeros(len(regions), dtype=bool)
    return Recognition(none, None, region_parts, 0.0, None,
                       _reasons(regions, none, rejected, region_parts, " or ".join(wanted)))


def _reasons(regions: np.ndarray, accepted: np.ndarray, rejected: list[Candidate],
             region_parts: dict[int, str | None], wanted: str) -> dict[int, str]:
    """Why each region that was not accepted was not: the rule that rejected the piece it is mostly on, or that it
    shows another part."""
    out: dict[int, str] = {}
    for m in np.unique(regions):
        sel = regions == m
        if accepted[sel].any():
            continue
        why = next((f"{c.part} candidate: {c.reason}" for c in rejected if c.mask[sel].mean() >= ACCEPT_FRACTION),
                   None)
        shows = region_parts.get(int(m))
        out[int(m)] = why or (f"shows the {shows}, not the {wanted}" if shows else f"not the {wanted}")
    return out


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
    mask = np.isin(regions, accepted)
    return Recognition(mask, None, {}, VLM_CONFIDENCE if mask.any() else 0.0)
