from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class InfoRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class PolicyInfo(_message.Message):
    __slots__ = ("obs_horizon", "horizon", "n_action_steps", "symmetric_yaw", "checkpoint_sha256")
    OBS_HORIZON_FIELD_NUMBER: _ClassVar[int]
    HORIZON_FIELD_NUMBER: _ClassVar[int]
    N_ACTION_STEPS_FIELD_NUMBER: _ClassVar[int]
    SYMMETRIC_YAW_FIELD_NUMBER: _ClassVar[int]
    CHECKPOINT_SHA256_FIELD_NUMBER: _ClassVar[int]
    obs_horizon: int
    horizon: int
    n_action_steps: int
    symmetric_yaw: str
    checkpoint_sha256: str
    def __init__(self, obs_horizon: _Optional[int] = ..., horizon: _Optional[int] = ..., n_action_steps: _Optional[int] = ..., symmetric_yaw: _Optional[str] = ..., checkpoint_sha256: _Optional[str] = ...) -> None: ...

class PolicyObservation(_message.Message):
    __slots__ = ("relative_pose", "actor_mesh_key", "object_mesh_key", "verb", "timestamp", "step_index", "actor_category", "object_category", "seed")
    RELATIVE_POSE_FIELD_NUMBER: _ClassVar[int]
    ACTOR_MESH_KEY_FIELD_NUMBER: _ClassVar[int]
    OBJECT_MESH_KEY_FIELD_NUMBER: _ClassVar[int]
    VERB_FIELD_NUMBER: _ClassVar[int]
    TIMESTAMP_FIELD_NUMBER: _ClassVar[int]
    STEP_INDEX_FIELD_NUMBER: _ClassVar[int]
    ACTOR_CATEGORY_FIELD_NUMBER: _ClassVar[int]
    OBJECT_CATEGORY_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    relative_pose: _containers.RepeatedScalarFieldContainer[float]
    actor_mesh_key: str
    object_mesh_key: str
    verb: str
    timestamp: float
    step_index: int
    actor_category: str
    object_category: str
    seed: int
    def __init__(self, relative_pose: _Optional[_Iterable[float]] = ..., actor_mesh_key: _Optional[str] = ..., object_mesh_key: _Optional[str] = ..., verb: _Optional[str] = ..., timestamp: _Optional[float] = ..., step_index: _Optional[int] = ..., actor_category: _Optional[str] = ..., object_category: _Optional[str] = ..., seed: _Optional[int] = ...) -> None: ...

class PredictRequest(_message.Message):
    __slots__ = ("observation",)
    OBSERVATION_FIELD_NUMBER: _ClassVar[int]
    observation: PolicyObservation
    def __init__(self, observation: _Optional[_Union[PolicyObservation, _Mapping]] = ...) -> None: ...

class ActionChunk(_message.Message):
    __slots__ = ("observation_timestamp", "step_index", "horizon", "poses", "gripper", "progress", "batch_size", "compute_ms")
    OBSERVATION_TIMESTAMP_FIELD_NUMBER: _ClassVar[int]
    STEP_INDEX_FIELD_NUMBER: _ClassVar[int]
    HORIZON_FIELD_NUMBER: _ClassVar[int]
    POSES_FIELD_NUMBER: _ClassVar[int]
    GRIPPER_FIELD_NUMBER: _ClassVar[int]
    PROGRESS_FIELD_NUMBER: _ClassVar[int]
    BATCH_SIZE_FIELD_NUMBER: _ClassVar[int]
    COMPUTE_MS_FIELD_NUMBER: _ClassVar[int]
    observation_timestamp: float
    step_index: int
    horizon: int
    poses: _containers.RepeatedScalarFieldContainer[float]
    gripper: _containers.RepeatedScalarFieldContainer[float]
    progress: _containers.RepeatedScalarFieldContainer[float]
    batch_size: int
    compute_ms: float
    def __init__(self, observation_timestamp: _Optional[float] = ..., step_index: _Optional[int] = ..., horizon: _Optional[int] = ..., poses: _Optional[_Iterable[float]] = ..., gripper: _Optional[_Iterable[float]] = ..., progress: _Optional[_Iterable[float]] = ..., batch_size: _Optional[int] = ..., compute_ms: _Optional[float] = ...) -> None: ...

class QueuedRequest(_message.Message):
    __slots__ = ("request_id", "reply_to", "deadline", "observation")
    REQUEST_ID_FIELD_NUMBER: _ClassVar[int]
    REPLY_TO_FIELD_NUMBER: _ClassVar[int]
    DEADLINE_FIELD_NUMBER: _ClassVar[int]
    OBSERVATION_FIELD_NUMBER: _ClassVar[int]
    request_id: str
    reply_to: str
    deadline: float
    observation: PolicyObservation
    def __init__(self, request_id: _Optional[str] = ..., reply_to: _Optional[str] = ..., deadline: _Optional[float] = ..., observation: _Optional[_Union[PolicyObservation, _Mapping]] = ...) -> None: ...

class WorkerError(_message.Message):
    __slots__ = ("code", "message")
    CODE_FIELD_NUMBER: _ClassVar[int]
    MESSAGE_FIELD_NUMBER: _ClassVar[int]
    code: int
    message: str
    def __init__(self, code: _Optional[int] = ..., message: _Optional[str] = ...) -> None: ...

class WorkerReply(_message.Message):
    __slots__ = ("request_id", "chunk", "error")
    REQUEST_ID_FIELD_NUMBER: _ClassVar[int]
    CHUNK_FIELD_NUMBER: _ClassVar[int]
    ERROR_FIELD_NUMBER: _ClassVar[int]
    request_id: str
    chunk: ActionChunk
    error: WorkerError
    def __init__(self, request_id: _Optional[str] = ..., chunk: _Optional[_Union[ActionChunk, _Mapping]] = ..., error: _Optional[_Union[WorkerError, _Mapping]] = ...) -> None: ...
