from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class Pose(_message.Message):
    __slots__ = ("position", "quat_xyzw")
    POSITION_FIELD_NUMBER: _ClassVar[int]
    QUAT_XYZW_FIELD_NUMBER: _ClassVar[int]
    position: _containers.RepeatedScalarFieldContainer[float]
    quat_xyzw: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, position: _Optional[_Iterable[float]] = ..., quat_xyzw: _Optional[_Iterable[float]] = ...) -> None: ...

class ResetRequest(_message.Message):
    __slots__ = ("task", "level", "seed", "split", "categories")
    class CategoriesEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: str
        def __init__(self, key: _Optional[str] = ..., value: _Optional[str] = ...) -> None: ...
    TASK_FIELD_NUMBER: _ClassVar[int]
    LEVEL_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    SPLIT_FIELD_NUMBER: _ClassVar[int]
    CATEGORIES_FIELD_NUMBER: _ClassVar[int]
    task: str
    level: str
    seed: int
    split: str
    categories: _containers.ScalarMap[str, str]
    def __init__(self, task: _Optional[str] = ..., level: _Optional[str] = ..., seed: _Optional[int] = ..., split: _Optional[str] = ..., categories: _Optional[_Mapping[str, str]] = ...) -> None: ...

class ObjectState(_message.Message):
    __slots__ = ("name", "category", "role", "pose", "mesh_sha256", "mesh_key")
    NAME_FIELD_NUMBER: _ClassVar[int]
    CATEGORY_FIELD_NUMBER: _ClassVar[int]
    ROLE_FIELD_NUMBER: _ClassVar[int]
    POSE_FIELD_NUMBER: _ClassVar[int]
    MESH_SHA256_FIELD_NUMBER: _ClassVar[int]
    MESH_KEY_FIELD_NUMBER: _ClassVar[int]
    name: str
    category: str
    role: str
    pose: Pose
    mesh_sha256: str
    mesh_key: str
    def __init__(self, name: _Optional[str] = ..., category: _Optional[str] = ..., role: _Optional[str] = ..., pose: _Optional[_Union[Pose, _Mapping]] = ..., mesh_sha256: _Optional[str] = ..., mesh_key: _Optional[str] = ...) -> None: ...

class Observation(_message.Message):
    __slots__ = ("session_id", "step", "sim_time", "ee", "gripper_opening", "held", "objects")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    STEP_FIELD_NUMBER: _ClassVar[int]
    SIM_TIME_FIELD_NUMBER: _ClassVar[int]
    EE_FIELD_NUMBER: _ClassVar[int]
    GRIPPER_OPENING_FIELD_NUMBER: _ClassVar[int]
    HELD_FIELD_NUMBER: _ClassVar[int]
    OBJECTS_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    step: int
    sim_time: float
    ee: Pose
    gripper_opening: float
    held: str
    objects: _containers.RepeatedCompositeFieldContainer[ObjectState]
    def __init__(self, session_id: _Optional[str] = ..., step: _Optional[int] = ..., sim_time: _Optional[float] = ..., ee: _Optional[_Union[Pose, _Mapping]] = ..., gripper_opening: _Optional[float] = ..., held: _Optional[str] = ..., objects: _Optional[_Iterable[_Union[ObjectState, _Mapping]]] = ...) -> None: ...

class SessionRequest(_message.Message):
    __slots__ = ("session_id",)
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    def __init__(self, session_id: _Optional[str] = ...) -> None: ...

class CommandPoseRequest(_message.Message):
    __slots__ = ("session_id", "target")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    TARGET_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    target: Pose
    def __init__(self, session_id: _Optional[str] = ..., target: _Optional[_Union[Pose, _Mapping]] = ...) -> None: ...

class CommandPoseResponse(_message.Message):
    __slots__ = ("ik_residual",)
    IK_RESIDUAL_FIELD_NUMBER: _ClassVar[int]
    ik_residual: float
    def __init__(self, ik_residual: _Optional[float] = ...) -> None: ...

class CommandGripperRequest(_message.Message):
    __slots__ = ("session_id", "closed")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    CLOSED_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    closed: bool
    def __init__(self, session_id: _Optional[str] = ..., closed: bool = ...) -> None: ...

class StepRequest(_message.Message):
    __slots__ = ("session_id", "steps", "target")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    STEPS_FIELD_NUMBER: _ClassVar[int]
    TARGET_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    steps: int
    target: Pose
    def __init__(self, session_id: _Optional[str] = ..., steps: _Optional[int] = ..., target: _Optional[_Union[Pose, _Mapping]] = ...) -> None: ...

class SuccessResponse(_message.Message):
    __slots__ = ("success", "subtask_success", "shortfall")
    SUCCESS_FIELD_NUMBER: _ClassVar[int]
    SUBTASK_SUCCESS_FIELD_NUMBER: _ClassVar[int]
    SHORTFALL_FIELD_NUMBER: _ClassVar[int]
    success: bool
    subtask_success: _containers.RepeatedScalarFieldContainer[bool]
    shortfall: str
    def __init__(self, success: bool = ..., subtask_success: _Optional[_Iterable[bool]] = ..., shortfall: _Optional[str] = ...) -> None: ...

class RenderRequest(_message.Message):
    __slots__ = ("session_id", "width", "height")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    WIDTH_FIELD_NUMBER: _ClassVar[int]
    HEIGHT_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    width: int
    height: int
    def __init__(self, session_id: _Optional[str] = ..., width: _Optional[int] = ..., height: _Optional[int] = ...) -> None: ...

class RenderResponse(_message.Message):
    __slots__ = ("png",)
    PNG_FIELD_NUMBER: _ClassVar[int]
    png: bytes
    def __init__(self, png: _Optional[bytes] = ...) -> None: ...

class CloseResponse(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...
