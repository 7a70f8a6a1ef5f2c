"""One part, not an average: the candidates for a part that must be one piece (a handle, a spout), judged by rules,
one chosen and the others rejected with their reason, and how sure the choice is.

A handle is a protrusion attached to the body at two places (a loop or an arch; or one whose far end comes back to
the body, a loop whose joins read as one) that a parallel gripper can close around. A spout is a protrusion
attached at one place whose far, open end stands off the body; a knob on a lid (on the top, within the body's
outline), a foot (its end low on the body) and a loop are not. A
vessel with no spout may have a pouring lip: one place where its rim stands out of the rim's circle.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from funcanon.align.frame import outlet
from funcanon.align.parts import RIM_BAND
from funcanon.align.surface import Surface

SINGLE_PARTS = ("handle", "spout")  # parts that serve as one piece: never the mean of several
GRIPPER_OPENING = 0.08  # m: a Panda's fingers open this far; a thicker handle cannot be closed around
KNOB_TOP = 0.05  # of the body's height: a protrusion whose lowest point is this near the top, on the top, is a knob
SPOUT_END_LOW = 0.25  # of the body's height: a spout's open end stands higher than this (a foot's is at the bottom)
LIP_BINS = 36  # angular bins of the rim's outline
LIP_RISE = 0.12  # of the body's radius: how far a lip stands out of the rim's circle
LIP_WIDTH = 8  # bins: a lip is local (an oval rim stands out in two broad places)
LIP_CLEAR = np.radians(25)  # a rim's bulge this near a handle's heading is where the handle joins, not a lip
LOOP_BACK = 0.53  # a far end nearer the body than this much of the piece's farthest stand-off comes back to it
TIP_NEAR = 0.15  # of a piece's extent: the points about its far end
SURE = 0.9  # confidence of a part that passes every rule and has no rival
LOOP_SURE = 0.6  # a loop whose two joins read as one
LIP_SURE = 0.7
FALLBACK_SURE = 0.8  # a fallback (a body to grasp) when nothing on the object could have been the part
FALLBACK_UNSURE = 0.3  # a fallback when a protrusion was there but was rejected


@dataclass
class Candidate:
    """One connected piece that could be the part: its points, a score (larger is better) and, when the rules
    reject it, why."""

    part: str
    mask: np.ndarray  # (N,) bool over the surface points
    score: float
    reason: str | None = None
    point: np.ndarray | None = None  # where v_o goes when it is not the rule's mean (a lip's tip)
    sure: float = SURE


@dataclass
class Choice:
    """The candidate chosen (None when none passed), the others with their reasons, and the confidence."""

    chosen: Candidate | None
    rejected: list[Candidate]
    confidence: float


def body_radius(s: Surface) -> float:
    """The median horizontal distance of the body's points from its axis."""
    body = ~s.protrusion
    if not body.any():
        return s.size / 2
    return float(np.median(np.linalg.norm(s.points[body, :2] - s.axis_xy, axis=1)))


def _components(s: Surface, kind: str) -> list[tuple[int, np.ndarray]]:
    return [(c, s.component == c) for c, k in sorted(s.component_kind.items()) if k == kind]


def handles(s: Surface, radius: float) -> list[Candidate]:
    """Every two-place protrusion (a loop, an arch), and every one-place one whose far end comes back to the body
    (a loop whose two joins read as one; not a knob or a stem), rejected where it is too thick to close a gripper
    around."""
    out = []
    for kind, sure in (("handle", SURE), ("spout", LOOP_SURE)):
        for _, mask in _components(s, kind):
            pts = s.points[mask]
            if kind == "spout" and (not _loops_back(s, mask) or _knob(s, pts, radius)):
                continue
            centred = pts - pts.mean(axis=0)
            thickness = float(np.ptp(centred @ np.linalg.svd(centred, full_matrices=False)[2][-1]))
            reason = None
            if thickness > GRIPPER_OPENING:
                reason = (f"{thickness * 1000:.0f} mm thick: wider than the gripper opens "
                          f"({GRIPPER_OPENING * 1000:.0f} mm)")
            out.append(Candidate("handle", mask, float(mask.sum()) * sure, reason, sure=sure))
    return out


def _loops_back(s: Surface, mask: np.ndarray, tip: np.ndarray | None = None) -> bool:
    """Whether a one-place protrusion's far end comes back to the body (a loop) instead of standing off it as a
    spout's open end does."""
    pts = s.points[mask]
    tip = outlet(pts, s.axis_xy) if tip is None else tip
    near_tip = np.linalg.norm(pts - tip, axis=1) <= TIP_NEAR * float(np.ptp(pts, axis=0).max())
    if not near_tip.any():
        return False
    return bool(np.mean(s.standoff[mask][near_tip]) < LOOP_BACK * float(s.standoff[mask].max()))


def _knob(s: Surface, pts: np.ndarray, radius: float) -> bool:
    """A piece on the top within the body's outline: a lid's knob, a fruit's stem."""
    off_axis = float(np.linalg.norm(pts.mean(axis=0)[:2] - s.axis_xy))
    return bool(pts[:, 2].min() >= s.body_top - KNOB_TOP * s.height and off_axis < radius)


def spouts(s: Surface, radius: float) -> list[Candidate]:
    """Every one-place protrusion, judged as a spout: rejected when it is a knob on the top or ends low."""
    out = []
    for _, mask in _components(s, "spout"):
        pts = s.points[mask]
        tip = outlet(pts, s.axis_xy)
        reach = float(np.linalg.norm(tip[:2] - s.axis_xy))
        reason = None
        if _knob(s, pts, radius):
            reason = "on the top, within the body's outline: a knob or a lid's grip, not a spout"
        elif tip[2] < SPOUT_END_LOW * s.height:
            reason = f"its end is low on the body (at {tip[2] / s.height:.0%} of its height): not a spout"
        elif _loops_back(s, mask, tip):
            reason = "its far end comes back to the body: a loop, not a spout"
        elif reach < radius:
            reason = "its end does not stand off the body"
        out.append(Candidate("spout", mask, reach - radius + float(tip[2]), reason))
    return out


def lip(s: Surface, radius: float) -> Candidate | None:
    """A pouring lip: the one place where the top band's outline stands out of its circle by LIP_RISE of the body's
    radius (a pitcher's, a measuring jug's; open or capped as scanners close them), away from where a handle joins.
    None for a round, an oval or a cornered outline."""
    band = ~s.protrusion & (s.points[:, 2] >= s.body_top - RIM_BAND * s.height)
    pts = s.points[band]
    if len(pts) < 2 * LIP_BINS:
        return None
    d = pts[:, :2] - s.axis_xy
    r = np.linalg.norm(d, axis=1)
    ang = np.arctan2(d[:, 1], d[:, 0])
    k = np.minimum(((ang + np.pi) / (2 * np.pi) * LIP_BINS).astype(int), LIP_BINS - 1)
    outline = np.array([np.percentile(r[k == i], 95) if (k == i).sum() >= 2 else np.nan for i in range(LIP_BINS)])
    if np.isnan(outline).sum() > LIP_BINS // 4:
        return None
    circle = float(np.nanmedian(outline))
    handle_at = [np.arctan2(*(s.points[m].mean(axis=0)[:2] - s.axis_xy)[::-1]) for _, m in _components(s, "handle")]
    centres = -np.pi + (np.arange(LIP_BINS) + 0.5) * 2 * np.pi / LIP_BINS
    near_handle = np.array([any(abs(np.angle(np.exp(1j * (c - h)))) < LIP_CLEAR for h in handle_at) for c in centres],
                           dtype=bool)
    high = (np.nan_to_num(outline, nan=0.0) - circle > LIP_RISE * radius) & ~near_handle
    high |= np.roll(high, 1) & np.roll(high, -1) & ~near_handle  # a bin the sample missed inside a lip
    if not high.any() or high.all():
        return None
    groups = _runs(high)
    if len(groups) != 1 or len(groups[0]) > LIP_WIDTH:
        return None
    sector = np.isin(k, groups[0])
    stand = r - circle
    on_lip = sector & (stand > 0.5 * LIP_RISE * radius)
    if on_lip.sum() < 3:
        return None
    idx = np.flatnonzero(band)[on_lip]
    far = stand[on_lip] >= stand[on_lip].max() - 0.25 * LIP_RISE * radius
    tip = s.points[idx[far]].mean(axis=0)
    tip[2] = float(s.points[idx, 2].max())
    mask = np.zeros(len(s.points), dtype=bool)
    mask[idx] = True
    rise = float(stand[on_lip].max()) / radius
    sure = min(LIP_SURE, LIP_SURE * rise / (2 * LIP_RISE) + 0.35)
    return Candidate("spout", mask, rise, None, point=tip, sure=sure)


def _runs(flags: np.ndarray) -> list[list[int]]:
    """Indices of the circular runs of True in `flags`."""
    n = len(flags)
    start = int(np.argmin(flags))  # a False: runs do not wrap past it
    runs: list[list[int]] = []
    for j in range(1, n + 1):
        i = (start + j) % n
        if flags[i]:
            if runs and runs[-1][-1] == (i - 1) % n:
                runs[-1].append(i)
            else:
                runs.append([i])
    return runs


def choose(candidates: list[Candidate]) -> Choice:
    """The best-scoring candidate that passes the rules; the rest rejected (the losers with the reason they lost).
    Confidence: the chosen one's, less when a rival nearly as good passed too."""
    passed = sorted((c for c in candidates if c.reason is None), key=lambda c: -c.score)
    rejected = [c for c in candidates if c.reason is not None]
    if not passed:
        return Choice(None, rejected, 0.0)
    best = passed[0]
    for c in passed[1:]:
        c.reason = f"another {c.part} was chosen (score {best.score:.3g} against {c.score:.3g})"
        rejected.append(c)
    rival = passed[1].score / best.score if len(passed) > 1 and best.score > 0 else 0.0
    return Choice(best, rejected, best.sure * (1.0 - 0.5 * min(max(rival, 0.0), 1.0)))


def candidates(s: Surface, part: str) -> list[Candidate]:
    """The pieces that could be `part` (one of SINGLE_PARTS): a spout's include a pouring lip when no protrusion
    passes as one."""
    radius = body_radius(s)
    if part == "handle":
        return handles(s, radius)
    found = spouts(s, radius)
    if not any(c.reason is None for c in found):
        lipped = lip(s, radius)
        if lipped is not None:
            found.append(lipped)
    return found


def off_body(point: np.ndarray, s: Surface, radius: float) -> bool:
    """Whether a handle's or a spout's v_o lies off the body (outside its outline, or above its top), as a piece
    that sticks out must: a mean of several pieces falls inside the body."""
    return bool(np.linalg.norm(point[:2] - s.axis_xy) >= 0.8 * radius or point[2] >= s.body_top)
