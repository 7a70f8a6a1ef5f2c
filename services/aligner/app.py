"""Aligner service: POST /align, POST /align/pair, GET /align/{key}/preview.png, POST /transfer. Transport and
caching only; the work is funcanon.align and funcanon.transfer. Results are cached in Redis under the mesh's
SHA-256, the parameters and the algorithm version; uploaded meshes are kept under their SHA-256, so later
requests can name them by key."""

from __future__ import annotations

import json
from pathlib import PurePath
from typing import Annotated, Any

import numpy as np
from fastapi import APIRouter, Depends, FastAPI, File, Form, HTTPException, Request, UploadFile
from fastapi.responses import Response
from prometheus_client import Counter
from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, field_validator

from funcanon.align import AlignError, align_detailed
from funcanon.align.frame import alignment_yaw
from funcanon.align.preview import preview_png
from funcanon.chat import ChatUnavailable
from funcanon.geometry import to_pose7
from funcanon.objects import FORMATS, MeshError, load_mesh
from funcanon.objects.mesh_io import MESH_KEY, NormalizedMesh, mesh_key
from funcanon.schemas import GRIPPER, VERBS, Pose
from funcanon.transfer import FORMS, VARIANTS, Frame, object_frame, surface_sample, transfer_step
from services.aligner.settings import AlignerSettings
from services.common.aligned import pack_surface, result_key
from services.common.app import create_service_app
from services.common.cache import ByteStore
from services.common.meshes import MeshStore

JSON = "application/json"
Action = Annotated[str, Form(description="grasp, place, insert, pour, water, stack, lift, push")]
Role = Annotated[str, Form(description="active or passive")]
Text = Annotated[str | None, Form()]
Choice = Annotated[str, Form()]
Up = Annotated[str | None, Form(description="the file's up axis: z (default) or y (glTF's default)")]
MeshFile = Annotated[UploadFile | None, File(description="OBJ, STL, PLY, GLB/GLTF or OFF")]


class TransferRequest(BaseModel):
    """A demonstration step and the meshes (by key) it goes from and to."""

    model_config = ConfigDict(extra="forbid")

    verb: str
    actor_poses: list[Pose] = Field(min_length=1, max_length=10_000,
                                    description="world poses of the source actor's body (of the TCP for the gripper)")
    object_pose: Pose = Field(description="world pose of the source object's body during the step")
    target_object_pose: Pose = Field(description="world pose of the target object's body")
    source_actor_key: str | None = Field(None, description="mesh key; none for the robot gripper")
    source_object_key: str
    target_actor_key: str | None = None
    target_object_key: str
    source_actor_category: str | None = None
    source_object_category: str | None = None
    target_actor_category: str | None = None
    target_object_category: str | None = None
    frames: str = "functional"
    form: str = "frame"

    @field_validator("verb", "frames", "form")
    @classmethod
    def _one_of(cls, v: str, info: ValidationInfo) -> str:
        choices = {"verb": VERBS, "frames": VARIANTS, "form": FORMS}[str(info.field_name)]
        if v not in choices:
            raise ValueError(f"unknown {info.field_name} '{v}': choose one of {', '.join(choices)}")
        return v


def _pose_array(p: Pose) -> np.ndarray:
    a = np.array([*p.position, *p.quat_xyzw], dtype=float)
    if not np.all(np.isfinite(a)) or np.linalg.norm(a[3:]) < 1e-9:
        raise HTTPException(422, "poses need finite positions and non-zero quaternions")
    return a


class Aligner:
    """What the routes share: the store of results and meshes, the settings, the cache's counter."""

    def __init__(self, settings: AlignerSettings, store: ByteStore, cache_events: Counter) -> None:
        self.settings, self.store, self.cache_events = settings, store, cache_events
        self.meshes = MeshStore(store, settings.cache_ttl_s, settings.max_faces)

    def mesh_bytes(self, upload: UploadFile | None, data: bytes | None, key: str | None) -> tuple[bytes, str, str]:
        """(bytes, format, sha256) of the mesh given by upload or by key."""
        if data is not None and upload is not None:
            fmt = PurePath(upload.filename or "").suffix.lstrip(".").lower()
            if fmt not in FORMATS:
                raise HTTPException(422, f"unsupported mesh format '{fmt or '?'}' (from the file name): use one of "
                                         f"{', '.join(FORMATS)}")
            return data, fmt, mesh_key(data)
        if key:
            stored = self.meshes.raw(key)
            if stored is None and self.store.degraded:  # not "not there": the store could not be asked
                raise HTTPException(503, f"the mesh store (Redis) is unavailable: the mesh under key {key} cannot be "
                                         "read now; try again, or upload it as `file`")
            if stored is None:
                raise HTTPException(404, f"no mesh stored under key {key}: upload it as `file` first")
            return stored[0], stored[1], key
        raise HTTPException(422, "give the mesh as a `file` upload or a `mesh_key`")

    def compute(self, data: bytes, fmt: str, sha: str, params: dict[str, Any]) -> bytes:
        """The frame's JSON, from the cache or aligned now (and cached, the mesh kept under its key)."""
        key = result_key(sha, params)
        cached = self.store.get(f"align:{key}")
        if cached is not None:
            self.cache_events.labels("hit").inc()
            return cached
        self.cache_events.labels("miss").inc()
        try:
            a = align_detailed(self.load(data, fmt, params["up"]), **{k: v for k, v in params.items() if k != "up"})
        except (MeshError, AlignError) as e:
            raise HTTPException(422, str(e)) from None
        except ChatUnavailable as e:
            raise HTTPException(503, f"the VLM classifier is unavailable: {e}") from None
        body = a.frame.model_dump()
        body.update(key=key, up=params["up"], preview_url=f"/align/{key}/preview.png")
        out = json.dumps(body).encode()
        self.meshes.put(sha, data, fmt)
        self.store.set(f"align:{key}:cloud", pack_surface(*surface_sample(a)), self.settings.cache_ttl_s)
        self.store.set(f"align:{key}", out, self.settings.cache_ttl_s)  # last: a reader finds both or neither
        return out

    def load(self, data: bytes, fmt: str, up: str | None = None) -> NormalizedMesh:
        try:
            return load_mesh(data, fmt, max_faces=self.settings.max_faces, up=up)
        except MeshError as e:
            raise HTTPException(422, str(e)) from None

    def preview(self, key: str) -> bytes:
        """The PNG of the alignment under `key`, rendered once."""
        png = self.store.get(f"preview:{key}")
        if png is not None:
            return png
        cached = self.store.get(f"align:{key}")
        if cached is None:
            raise HTTPException(404, f"no alignment under key {key}")
        frame = json.loads(cached)
        data, fmt, _ = self.mesh_bytes(None, None, frame["mesh_sha256"])
        p = {k: frame[k] for k in ("action", "role", "category", "features", "classifier", "mode")}
        try:
            png = preview_png(align_detailed(self.load(data, fmt, frame.get("up")), **p))
        except (MeshError, AlignError, ChatUnavailable) as e:
            raise HTTPException(422, str(e)) from None
        self.store.set(f"preview:{key}", png, self.settings.cache_ttl_s)
        return png

    def frame_for(self, key: str | None, category: str | None, verb: str, role: str, variant: str) -> Frame:
        if key is None:
            return Frame.identity()
        data, fmt, _ = self.mesh_bytes(None, None, key)
        try:
            return object_frame(self.load(data, fmt), category, verb, role, variant)
        except (MeshError, AlignError) as e:
            raise HTTPException(422, str(e)) from None


def _aligner(request: Request) -> Aligner:
    return request.app.state.aligner


Service = Annotated[Aligner, Depends(_aligner)]
router = APIRouter()


def _params(action: str, role: str, category: str | None, features: str, classifier: str, mode: str,
            up: str | None) -> dict[str, Any]:
    if up not in (None, "", "z", "y"):
        raise HTTPException(422, f"unknown up axis '{up[:20]}': use z or y")
    return {"action": action, "role": role, "category": category or None, "features": features,
            "classifier": classifier, "mode": mode, "up": up or None}


@router.post("/align", responses={200: {"content": {JSON: {}}}, 404: {}, 413: {}, 422: {}, 503: {}})
def align_route(
    aligner: Service, action: Action, role: Role,
    file: MeshFile = None,
    mesh_key: Text = None, category: Text = None,
    features: Choice = "geometric", classifier: Choice = "rules", mode: Choice = "functional", up: Up = None,
) -> Response:
    """The functional frame of the mesh for (action, role), in the file's coordinates (cached), with `found`,
    `confidence` and `fallback`: whether the part that serves was recognised, and how sure that is."""
    data = file.file.read() if file is not None else None
    mesh = aligner.mesh_bytes(file, data, mesh_key)
    return Response(aligner.compute(*mesh, _params(action, role, category, features, classifier, mode, up)),
                    media_type=JSON)


@router.post("/align/pair", responses={200: {"content": {JSON: {}}}, 404: {}, 413: {}, 422: {}, 503: {}})
def align_pair_route(
    aligner: Service, action: Action, role: Role,
    source: MeshFile = None, target: MeshFile = None,
    source_key: Text = None, target_key: Text = None, category: Text = None,
    features: Choice = "geometric", classifier: Choice = "rules", mode: Choice = "functional", up: Up = None,
) -> dict[str, Any]:
    """Both frames and `alignment_yaw`, the rotation about z carrying the source's functional vector onto the
    target's."""
    p = _params(action, role, category, features, classifier, mode, up)
    src = json.loads(aligner.compute(*aligner.mesh_bytes(source, source.file.read() if source else None, source_key),
                                     p))
    tgt = json.loads(aligner.compute(*aligner.mesh_bytes(target, target.file.read() if target else None, target_key),
                                     p))
    return {"source": src, "target": tgt, "alignment_yaw": round(alignment_yaw(src["yaw"], tgt["yaw"]), 6)}


@router.get("/meshes/{key}", response_class=Response,
            responses={200: {"content": {"application/octet-stream": {}}}, 404: {}, 422: {}})
def mesh_route(aligner: Service, key: str) -> Response:
    """The mesh file stored under `key` (its SHA-256), its format in `X-Mesh-Format`: for a client that tracks
    the object by its shape (the gateway's depth camera)."""
    if not MESH_KEY.match(key):
        raise HTTPException(422, f"'{key[:80]}' is not a mesh key (64 hex digits of SHA-256)")
    data, fmt, _ = aligner.mesh_bytes(None, None, key)
    return Response(data, media_type="application/octet-stream", headers={"X-Mesh-Format": fmt})


@router.get("/align/{key}/preview.png", response_class=Response,
            responses={200: {"content": {"image/png": {}}}, 404: {}})
def preview_route(aligner: Service, key: str) -> Response:
    """A PNG of the regions (accepted ones marked) and the frame's axes."""
    return Response(aligner.preview(key), media_type="image/png")


@router.post("/transfer", responses={200: {"content": {JSON: {}}}, 404: {}, 422: {}})
def transfer_route(aligner: Service, req: TransferRequest) -> dict[str, Any]:
    """A demonstration step carried from a source actor and object to a target pair through their frames
    (`frames`: functional, raw or geom-only; `form`: frame, or the paper's translation)."""
    if (req.source_actor_key is None) != (req.target_actor_key is None):
        raise HTTPException(422, "give both actor keys, or neither (the actor is then the robot gripper)")
    actor = GRIPPER if req.source_actor_key is None else "actor"
    frame = aligner.frame_for
    frames = (frame(req.source_actor_key, req.source_actor_category, req.verb, "active", req.frames),
              frame(req.source_object_key, req.source_object_category, req.verb, "passive", req.frames),
              frame(req.target_actor_key, req.target_actor_category, req.verb, "active", req.frames),
              frame(req.target_object_key, req.target_object_category, req.verb, "passive", req.frames))
    poses = np.array([_pose_array(p) for p in req.actor_poses])
    body, relative = transfer_step(req.verb, actor, poses, _pose_array(req.object_pose),
                                   _pose_array(req.target_object_pose), frames, req.form)
    return {"verb": req.verb, "frames": req.frames, "form": req.form,
            "actor_poses": [{"position": _round(p[:3]), "quat_xyzw": _round(p[3:])} for p in to_pose7(body)],
            "relative_poses": [{"position": _round(p[:3]), "quat_xyzw": _round(p[3:])} for p in to_pose7(relative)]}


def create_app(settings: AlignerSettings | None = None, store: ByteStore | None = None) -> FastAPI:
    settings = settings or AlignerSettings()
    store = store or ByteStore(settings.redis_url)
    upload = int(settings.max_upload_mb * 1e6)
    app = create_service_app("aligner", settings, readiness={"redis": store.ping}, optional=frozenset({"redis"}),
                             body_limits={"/align": upload, "/align/pair": 2 * upload})
    cache_events = Counter("funcanon_align_cache_total", "alignment cache lookups", ["result"],
                           registry=app.state.metrics.registry)
    app.state.aligner = Aligner(settings, store, cache_events)
    app.include_router(router)
    return app


def _round(v: np.ndarray) -> list[float]:
    return [round(float(x), 6) for x in v]


app = create_app()
