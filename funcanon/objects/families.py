"""Procedural object families with ground-truth part labels per face.

Every family draws instances from seeded parameters (sizes, wall thickness, handle shape, height and angle,
spout length, angle and height) and gives each instance a random yaw convention, as real mesh collections
do. Objects are built in metres, z up, base at z = 0; hollow containers come with convex wall pieces.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from itertools import pairwise
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from funcanon.objects.shapes import Bore, Part, box, combine, revolve, tube, vessel


@dataclass
class ProceduralObject:
    """One generated instance: its mesh in the normalised frame, per-face part labels, convex pieces."""

    category: str
    seed: int
    params: dict[str, float | str]
    yaw_convention: float  # rad: the random yaw applied after building (handle along +x before it)
    axis_xy: tuple[float, float]  # the body's central vertical axis in the normalised frame
    part: Part

    @property
    def mesh(self) -> trimesh.Trimesh:
        return self.part.mesh

    @property
    def functional(self) -> dict[str, list[str]]:
        """"verb/role" -> the ground-truth part labels that serve it, for this object's family."""
        return APPLIES[self.category]

    @property
    def labels(self) -> np.ndarray:
        return self.part.labels

    @property
    def outlet(self) -> np.ndarray | None:
        """The centre of the spout's opening at its tip (normalised frame), where poured liquid leaves; None for
        a vessel without a spout."""
        return self._on_spout("outlet")

    @property
    def inlet(self) -> np.ndarray | None:
        """The centre of the spout's bore where it leaves the body's wall (normalised frame); None without a
        spout."""
        return self._on_spout("inlet")

    def _on_spout(self, name: str) -> np.ndarray | None:
        if f"{name}_x" not in self.params:
            return None
        x, z = float(self.params[f"{name}_x"]), float(self.params[f"{name}_z"])  # built on the -x side, y = 0
        c, s = np.cos(self.yaw_convention), np.sin(self.yaw_convention)
        return np.array([self.axis_xy[0] + c * x, self.axis_xy[1] + s * x, z])

    def sidecar(self) -> dict[str, Any]:
        """The JSON written beside the mesh: parameters, yaw convention and a part label per face."""
        return {"category": self.category, "seed": self.seed, "params": self.params,
                "yaw_convention": self.yaw_convention, "axis_xy": list(self.axis_xy),
                "face_labels": self.labels.tolist(),
                "functional_parts": self.functional, "n_convex_parts": len(self.part.convex),
                "convex_parts": [np.round(c, 6).tolist() for c in self.part.convex]}

    def save(self, path: str | Path) -> Path:
        """Write the mesh (format from the suffix) and `<path>.parts.json`; returns the sidecar path."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        self.mesh.export(path)
        side = path.with_name(path.name + ".parts.json")
        side.write_text(json.dumps(self.sidecar()))
        return side


Builder = Callable[[np.random.Generator], tuple[Part, dict[str, float | str]]]
FAMILIES: dict[str, Builder] = {}
# (verb, role) pairs that apply to a family, and which ground-truth parts serve each
APPLIES: dict[str, dict[str, list[str]]] = {}


def family(name: str, applies: dict[str, list[str]]) -> Callable[[Builder], Builder]:
    def register(fn: Builder) -> Builder:
        FAMILIES[name] = fn
        APPLIES[name] = applies
        return fn

    return register


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


def _c_handle(rng: np.random.Generator, attach_r: float, z_lo: float, z_hi: float, scale: float,
              reach: tuple[float, float] = (0.5, 0.9)) -> tuple[Part, dict[str, float | str]]:
    """A C- or D-shaped handle on the +x side between heights z_lo and z_hi, tilted by a random angle."""
    shape = str(rng.choice(["round", "d"]))
    reach_len = _u(rng, *reach) * (z_hi - z_lo)
    tilt = _u(rng, -0.25, 0.25)
    thick = _u(rng, 0.09, 0.14) * scale
    aspect = _u(rng, 0.55, 1.0)
    t = np.linspace(0, np.pi, 28)
    power = 1.0 if shape == "round" else 0.45
    x = attach_r - 0.6 * thick + reach_len * np.sin(t) ** power
    z = (z_lo + z_hi) / 2 + (z_hi - z_lo) / 2 * np.cos(t) + np.tan(tilt) * (x - attach_r)
    path = np.stack([x, np.zeros_like(x), z], axis=1)
    params: dict[str, float | str] = {"handle_shape": shape, "handle_reach": reach_len, "handle_tilt": tilt,
                                      "handle_thickness": thick, "handle_z_lo": z_lo, "handle_z_hi": z_hi}
    return tube(path, thick, "handle", aspect=aspect), params


def _spout(rng: np.random.Generator, body: dict[str, float | str], attach_r: float, z0: float, length: float,
           elev: float, r0: float, r1: float, wall: float) -> tuple[Part, dict[str, float | str]]:
    """A hollow tapered spout leaving the body (made from its `params`) at height z0 on the -x side, rising at
    `elev` rad; the body's wall is open where the spout's bore passes through it, and only there, so liquid
    can run out through the spout and nowhere else."""
    s = np.linspace(0, 1, 12)
    start = np.array([-(attach_r - 0.4 * r0), 0.0, z0])  # from just inside the wall
    direction = np.array([-np.cos(elev), 0.0, np.sin(elev)])
    path = start + (length + 0.4 * r0) * s[:, None] * direction
    radii = r0 + (r1 - r0) * s
    part = tube(path, radii, "spout", inner=radii - wall)
    part.convex = [np.column_stack([c[:, :2], np.maximum(c[:, 2], 0.0)]) for c in part.convex]  # none below the base
    # the bore where it crosses the wall, out to the middle of the spout's wall: the body's wall opens there
    bore = Bore(start - 0.5 * r0 * direction, direction, r0 - wall / 2, 2.5 * r0)
    part = combine([_vessel_body(body, bore), part])
    tip = path[-1]  # the outlet: the centre of the opening at the spout's tip, where the liquid leaves
    return part, {"spout_length": length, "spout_angle": elev, "spout_height": z0, "spout_r0": r0, "spout_r1": r1,
                  "spout_bore": float(r1 - wall), "outlet_x": float(tip[0]), "outlet_z": float(tip[2]),
                  "inlet_x": -float(attach_r), "inlet_z": float(z0)}


SPOUT_WALL = 0.002  # m: a spout's wall, at most


def _cylinder_profile(r_bottom: float, r_top: float, h: float, bulge: float = 0.0, n: int = 8
                      ) -> list[tuple[float, float]]:
    z = np.linspace(0, h, n)
    r = r_bottom + (r_top - r_bottom) * z / h + bulge * np.sin(np.pi * z / h)
    return list(zip(r.tolist(), z.tolist(), strict=True))


OPEN_CONTAINER = {"grasp/passive": ["body"], "place/active": ["base"], "insert/active": ["base"],
                  "insert/passive": ["rim"], "pour/active": ["rim"], "pour/passive": ["rim"],
                  "place/passive": ["interior"], "stack/active": ["base"]}
HANDLED = {**OPEN_CONTAINER, "grasp/passive": ["handle"], "lift/passive": ["handle"]}
SPOUTED = {**HANDLED, "pour/active": ["spout"], "water/active": ["spout"]}
SOLID = {"grasp/passive": ["body"], "place/active": ["base"], "stack/active": ["base"], "stack/passive": ["top"],
         "push/passive": ["body"]}


def _vessel_body(params: dict[str, float | str], bore: Bore | None = None) -> Part:
    """The open vessel of `_vessel_with`'s parameters, its wall open where a spout's `bore` crosses it."""
    p = {k: float(v) for k, v in params.items() if k in ("radius_bottom", "radius_top", "height", "wall", "bulge")}
    profile = _cylinder_profile(p["radius_bottom"], p["radius_top"], p["height"], p["bulge"])
    return vessel(profile, p["wall"], rim_band=0.1 * p["height"], bore=bore)


def _vessel_params(rng: np.random.Generator, r_bottom: float, r_top: float, h: float, bulge: float = 0.0
                   ) -> dict[str, float | str]:
    return {"radius_bottom": r_bottom, "radius_top": r_top, "height": h, "wall": _u(rng, 0.0025, 0.006),
            "bulge": bulge}


def _vessel_with(rng: np.random.Generator, r_bottom: float, r_top: float, h: float, bulge: float = 0.0
                 ) -> tuple[Part, dict[str, float | str], float]:
    params = _vessel_params(rng, r_bottom, r_top, h, bulge)
    return _vessel_body(params), params, float(params["wall"])


@family("mug", HANDLED)
def mug(rng: np.random.Generator) -> tuple[Part, dict[str, float | str]]:
    r, h = _u(rng, 0.035, 0.05), _u(rng, 0.08, 0.12)
    body, params, _ = _vessel_with(rng, r, r * _u(rng, 0.95, 1.1), h)
    handle, hp = _c_handle(rng, r, h * _u(rng, 0.2, 0.35), h * _u(rng, 0.7, 0.85), r)
    return combine([body, handle]), {**params, **hp}


@family("cup", OPEN_CONTAINER)
def cup(rng: np.random.Generator) -> tuple[Part, dict[str, float | str]]:
    r, h = _u(rng, 0.03, 0.045), _u(rng, 0.08, 0.13)
    body, params, _ = _vessel_with(rng, r, r * _u(rng, 1.1, 1.35), h)
    return body, params


@family("teacup", HANDLED)
def teacup(rng: np.random.Generator) -> tuple[Part, dict[str, float | str]]:
    r, h = _u(rng, 0.025, 0.035), _u(rng, 0.045, 0.065)
    r_top = r * _u(rng, 1.4, 1.7)
    body, params, _ = _vessel_with(rng, r, r_top, h, bulge=_u(rng, 0.0, 0.006))
    z_lo, z_hi = h * 0.3, h * 0.85
    attach = r + (r_top - r) * 0.55
    handle, hp = _c_handle(rng, attach, z_lo, z_hi, r, reach=(0.5, 0.8))
    return combine([body, handle]), {**params, **hp}


@family("pitcher", SPOUTED)
def pitcher(rng: np.random.Generator) -> tuple[Part, dict[str, float | str]]:
    r, h = _u(rng, 0.045, 0.065), _u(rng, 0.16, 0.24)
    params = _vessel_params(rng, r, r * _u(rng, 0.9, 1.05), h)  # the spout makes the body, open at its bore
    wall = float(params["wall"])
    handle, hp = _c_handle(rng, r, h * _u(rng, 0.3, 0.45), h * _u(rng, 0.8, 0.9), r, reach=(0.35, 0.5))
    r_lip = r * _u(rng, 0.25, 0.35)
    spouted, sp = _spout(rng, params, r, h * 0.9, r * _u(rng, 0.35, 0.6), _u(rng, 0.3, 0.6), r_lip, r_lip * 0.8,
                         wall)
    return combine([spouted, handle]), {**params, **hp, **sp}


def _spouted_vessel(rng: np.random.Generator, r_bottom: float, r_top: float, h: float, bulge: float,
                    spout_len: tuple[float, float], spout_angle: tuple[float, float], bore: tuple[float, float],
                    handle_z: tuple[float, float]) -> tuple[Part, dict[str, float | str]]:
    """A vessel with a spout rooted just above its floor, as real kettles', teapots' and watering cans' are (they
    pour to the last drop), rising at `spout_angle` (rad) for `spout_len` (fractions of the height) to an opening
    whose bore has a radius in `bore` (m; real ones are 8-15 mm across): the liquid runs out through it before
    the rim comes down to it."""
    params = _vessel_params(rng, r_bottom, r_top, h, bulge)  # the spout makes the body, open at its bore
    wall = min(float(params["wall"]), SPOUT_WALL)
    drop = _u(rng, 0.001, 0.002)  # m: the bottom of the bore below the floor's top (no step to climb into it)
    r1 = _u(rng, *bore) + wall
    length, elev, r0 = h * _u(rng, *spout_len), _u(rng, *spout_angle), r1 / _u(rng, 0.5, 0.8)
    z_s = float(params["wall"]) + (r0 - wall) - drop  # the bore at the floor: nothing is left behind
    r_at = float(np.interp(z_s, [0, h], [r_bottom, r_top])) + bulge * float(np.sin(np.pi * z_s / h))
    spouted, sp = _spout(rng, params, r_at, z_s, length, elev, r0, r1, wall)
    z_lo, z_hi = h * handle_z[0], h * handle_z[1]
    r_h = float(np.interp((z_lo + z_hi) / 2, [0, h], [r_bottom, r_top])) + bulge * 0.9
    handle, hp = _c_handle(rng, r_h, z_lo, z_hi, max(r_bottom, r_top))
    return combine([spouted, handle]), {**params, **sp, **hp}


@family("kettle", SPOUTED)
def kettle(rng: np.random.Generator) -> tuple[Part, dict[str, float | str]]:
    r = _u(rng, 0.065, 0.085)
    return _spouted_vessel(rng, r, r * _u(rng, 0.65, 0.85), _u(rng, 0.15, 0.2), 0.0, (0.5, 0.7), (0.75, 0.95),
                           (0.005, 0.0075), (0.35, 0.92))


@family("teapot", SPOUTED)
def teapot(rng: np.random.Generator) -> tuple[Part, dict[str, float | str]]:
    r = _u(rng, 0.05, 0.065)
    return _spouted_vessel(rng, r, r * _u(rng, 0.55, 0.75), _u(rng, 0.09, 0.13), r * _u(rng, 0.25, 0.4),
                           (0.6, 0.9), (0.6, 0.9), (0.004, 0.006), (0.3, 0.85))


@family("watering can", SPOUTED)
def watering_can(rng: np.random.Generator) -> tuple[Part, dict[str, float | str]]:
    r = _u(rng, 0.06, 0.085)
    return _spouted_vessel(rng, r, r * _u(rng, 0.85, 1.0), _u(rng, 0.16, 0.22), 0.0, (0.7, 1.1), (0.6, 0.85),
                           (0.0045, 0.0065), (0.45, 0.95))


@family("bowl", OPEN_CONTAINER)
def bowl(rng: np.random.Generator) -> tuple[Part, dict[str, float | str]]:
    r_top, h = _u(rng, 0.06, 0.09), _u(rng, 0.04, 0.07)
    r_foot = r_top * _u(rng, 0.35, 0.5)
    z = np.linspace(0, 1, 9)
    r = r_foot + (r_top - r_foot) * np.sin(z * np.pi / 2) ** _u(rng, 0.6, 0.9)
    wall = _u(rng, 0.003, 0.006)
    part = vessel(list(zip(r.tolist(), (z * h).tolist(), strict=True)), wall, rim_band=0.12 * h)
    return part, {"radius_top": r_top, "radius_foot": r_foot, "height": h, "wall": wall}


@family("plant pot", {**OPEN_CONTAINER, "water/passive": ["rim"]})
def plant_pot(rng: np.random.Generator) -> tuple[Part, dict[str, float | str]]:
    r, h = _u(rng, 0.045, 0.07), _u(rng, 0.08, 0.13)
    body, params, _ = _vessel_with(rng, r, r * _u(rng, 1.2, 1.45), h)
    return body, params


@family("box", SOLID)
def box_family(rng: np.random.Generator) -> tuple[Part, dict[str, float | str]]:
    ex = [_u(rng, 0.05, 0.1), _u(rng, 0.1, 0.2), _u(rng, 0.1, 0.25)]
    part = box(ex, [0, 0, ex[2] / 2], {"+z": "top", "-z": "base", "*": "body"})
    return part, {"size_x": ex[0], "size_y": ex[1], "size_z": ex[2]}


def _closed_revolved(profile: list[tuple[float, float]], labels: list[str]) -> Part:
    prof = np.asarray(profile)
    solids = [np.array([(0, z0), (r0, z0), (r1, z1), (0, z1)]) for (r0, z0), (r1, z1) in pairwise(prof[1:-1])]
    return revolve(profile, labels, 40, solids, solid_sectors=1)


@family("can", SOLID)
def can(rng: np.random.Generator) -> tuple[Part, dict[str, float | str]]:
    r, h = _u(rng, 0.03, 0.05), _u(rng, 0.08, 0.15)
    prof = [(0.0, 0.0), (r, 0.0), (r, h * 0.1), (r, h * 0.9), (r, h), (0.0, h)]
    part = _closed_revolved(prof, ["base", "body", "body", "body", "top"])
    return part, {"radius": r, "height": h}


@family("cookie", SOLID)
def cookie(rng: np.random.Generator) -> tuple[Part, dict[str, float | str]]:
    r, h = _u(rng, 0.025, 0.045), _u(rng, 0.007, 0.014)
    prof = [(0.0, 0.0), (r * 0.97, 0.0), (r, h * 0.5), (r * 0.97, h), (0.0, h)]
    part = _closed_revolved(prof, ["base", "body", "body", "top"])
    return part, {"radius": r, "height": h}


@family("apple", {"grasp/passive": ["body"], "place/active": ["base"], "push/passive": ["body"]})
def apple(rng: np.random.Generator) -> tuple[Part, dict[str, float | str]]:
    r = _u(rng, 0.032, 0.045)
    squash = _u(rng, 0.8, 0.95)
    phi = np.linspace(0.12, np.pi - 0.12, 40)
    rr = r * np.sin(phi) * (1 + 0.08 * np.sin(2 * phi))
    zz = r * squash * (1 - np.cos(phi))
    zz -= zz[0]
    prof = [(0.0, 0.0), *zip(rr.tolist(), zz.tolist(), strict=True), (0.0, float(zz[-1]) - 0.004)]
    labels = ["base" if z < 0.08 * zz[-1] else "body" for z in [0.0, *zz.tolist()]][: len(prof) - 1]
    part = _closed_revolved(prof, labels)
    top = float(zz[-1]) - 0.004
    stem_h = _u(rng, 0.008, 0.015)
    stem = tube(np.array([[0, 0, top - 0.003], [0.001, 0, top + stem_h * 0.5], [0.003, 0, top + stem_h]]),
                0.0015, "stem", sections=8)
    return combine([part, stem]), {"radius": r, "squash": squash, "stem": stem_h}


@family("cupboard", {"place/passive": ["shelf"]})
def cupboard(rng: np.random.Generator) -> tuple[Part, dict[str, float | str]]:
    w, d, h = _u(rng, 0.3, 0.5), _u(rng, 0.2, 0.3), _u(rng, 0.3, 0.5)
    t = _u(rng, 0.012, 0.02)
    n_shelves = int(rng.integers(1, 3))
    # open front faces +x before the yaw convention
    boards = [
        box([d, w, t], [0, 0, t / 2], {"+z": "shelf", "*": "body"}),
        box([d, w, t], [0, 0, h - t / 2], "body"),
        box([d, t, h - 2 * t], [0, -w / 2 + t / 2, h / 2], "body"),
        box([d, t, h - 2 * t], [0, w / 2 - t / 2, h / 2], "body"),
        box([t, w - 2 * t, h - 2 * t], [-d / 2 + t / 2, 0, h / 2], "body"),
    ]
    for k in range(n_shelves):
        z = h * (k + 1) / (n_shelves + 1)
        boards.append(box([d - t, w - 2 * t, t], [t / 2, 0, z], {"+z": "shelf", "*": "body"}))
    return combine(boards), {"width": w, "depth": d, "height": h, "board": t, "shelves": n_shelves}


@family("basket", {"place/passive": ["interior"], "grasp/passive": ["handle"], "place/active": ["base"],
                   "insert/passive": ["rim"]})
def basket(rng: np.random.Generator) -> tuple[Part, dict[str, float | str]]:
    lx, ly, h = _u(rng, 0.2, 0.32), _u(rng, 0.14, 0.22), _u(rng, 0.08, 0.14)
    t = _u(rng, 0.005, 0.01)
    band = 0.1 * h

    def wall(ext: list[float], ctr: list[float], inward: str) -> list[Part]:
        lower = box([ext[0], ext[1], h - band - t], [ctr[0], ctr[1], t + (h - band - t) / 2],
                    {inward: "interior", "*": "body"})
        upper = box([ext[0], ext[1], band], [ctr[0], ctr[1], h - band / 2], "rim")
        return [lower, upper]

    parts = [box([lx, ly, t], [0, 0, t / 2], {"+z": "interior", "-z": "base", "*": "body"})]
    parts += wall([t, ly, 0], [lx / 2 - t / 2, 0], "-x") + wall([t, ly, 0], [-lx / 2 + t / 2, 0], "+x")
    parts += wall([lx - 2 * t, t, 0], [0, ly / 2 - t / 2], "-y") + wall([lx - 2 * t, t, 0], [0, -ly / 2 + t / 2], "+y")
    # an arched carrying handle over the top, across the short side
    a = np.linspace(0, np.pi, 24)
    arch_h = _u(rng, 0.5, 0.9) * h
    path = np.stack([np.zeros_like(a), (ly / 2 - t / 2) * np.cos(a), h - band / 2 + arch_h * np.sin(a)], axis=1)
    parts.append(tube(path, _u(rng, 0.004, 0.007), "handle"))
    return combine(parts), {"length": lx, "width": ly, "height": h, "wall": t, "arch": arch_h}


CATEGORIES: tuple[str, ...] = tuple(FAMILIES)


def make_object(category: str, seed: int = 0) -> ProceduralObject:
    """Instance `seed` of a family, in the normalised frame (footprint centred, base at z = 0), random yaw."""
    if category not in FAMILIES:
        raise ValueError(f"unknown category '{category}': choose one of {', '.join(CATEGORIES)}")
    rng = np.random.default_rng([seed, sorted(FAMILIES).index(category)])
    part, params = FAMILIES[category](rng)
    yaw = float(rng.uniform(-np.pi, np.pi))
    rot = trimesh.transformations.rotation_matrix(yaw, [0, 0, 1])
    part = part.transformed(rot)
    lo, hi = part.mesh.bounds
    shift = trimesh.transformations.translation_matrix([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]])
    part = part.transformed(shift)
    axis = (float(shift[0, 3]), float(shift[1, 3]))  # where the body's axis (the build origin) went
    return ProceduralObject(category, seed, params, yaw, axis, part)
