from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class DemoState(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    DEMO_STATE_UNSPECIFIED: _ClassVar[DemoState]
    RECORDING: _ClassVar[DemoState]
    COMPLETE: _ClassVar[DemoState]
    INCOMPLETE: _ClassVar[DemoState]
    DISCARDED: _ClassVar[DemoState]
DEMO_STATE_UNSPECIFIED: DemoState
RECORDING: DemoState
COMPLETE: DemoState
INCOMPLETE: DemoState
DISCARDED: DemoState

class Vector3(_message.Message):
    __slots__ = ("x", "y", "z")
    X_FIELD_NUMBER: _ClassVar[int]
    Y_FIELD_NUMBER: _ClassVar[int]
    Z_FIELD_NUMBER: _ClassVar[int]
    x: float
    y: float
    z: float
    def __init__(self, x: _Optional[float] = ..., y: _Optional[float] = ..., z: _Optional[float] = ...) -> None: ...

class Quaternion(_message.Message):
    __slots__ = ("x", "y", "z", "w")
    X_FIELD_NUMBER: _ClassVar[int]
    Y_FIELD_NUMBER: _ClassVar[int]
    Z_FIELD_NUMBER: _ClassVar[int]
    W_FIELD_NUMBER: _ClassVar[int]
    x: float
    y: float
    z: float
    w: float
    def __init__(self, x: _Optional[float] = ..., y: _Optional[float] = ..., z: _Optional[float] = ..., w: _Optional[float] = ...) -> None: ...

class Pose(_message.Message):
    __slots__ = ("position", "orientation")
    POSITION_FIELD_NUMBER: _ClassVar[int]
    ORIENTATION_FIELD_NUMBER: _ClassVar[int]
    position: Vector3
    orientation: Quaternion
    def __init__(self, position: _Optional[_Union[Vector3, _Mapping]] = ..., orientation: _Optional[_Union[Quaternion, _Mapping]] = ...) -> None: ...

class TrackerSample(_message.Message):
    __slots__ = ("time", "tool", "position", "orientation", "quality", "sequence", "process_on", "process_level")
    TIME_FIELD_NUMBER: _ClassVar[int]
    TOOL_FIELD_NUMBER: _ClassVar[int]
    POSITION_FIELD_NUMBER: _ClassVar[int]
    ORIENTATION_FIELD_NUMBER: _ClassVar[int]
    QUALITY_FIELD_NUMBER: _ClassVar[int]
    SEQUENCE_FIELD_NUMBER: _ClassVar[int]
    PROCESS_ON_FIELD_NUMBER: _ClassVar[int]
    PROCESS_LEVEL_FIELD_NUMBER: _ClassVar[int]
    time: float
    tool: str
    position: Vector3
    orientation: Quaternion
    quality: float
    sequence: int
    process_on: bool
    process_level: float
    def __init__(self, time: _Optional[float] = ..., tool: _Optional[str] = ..., position: _Optional[_Union[Vector3, _Mapping]] = ..., orientation: _Optional[_Union[Quaternion, _Mapping]] = ..., quality: _Optional[float] = ..., sequence: _Optional[int] = ..., process_on: _Optional[bool] = ..., process_level: _Optional[float] = ...) -> None: ...

class RecordRequest(_message.Message):
    __slots__ = ("action", "skill", "tool", "note", "end_time")
    class Action(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
        __slots__ = ()
        ACTION_UNSPECIFIED: _ClassVar[RecordRequest.Action]
        START: _ClassVar[RecordRequest.Action]
        STOP: _ClassVar[RecordRequest.Action]
        DISCARD: _ClassVar[RecordRequest.Action]
    ACTION_UNSPECIFIED: RecordRequest.Action
    START: RecordRequest.Action
    STOP: RecordRequest.Action
    DISCARD: RecordRequest.Action
    ACTION_FIELD_NUMBER: _ClassVar[int]
    SKILL_FIELD_NUMBER: _ClassVar[int]
    TOOL_FIELD_NUMBER: _ClassVar[int]
    NOTE_FIELD_NUMBER: _ClassVar[int]
    END_TIME_FIELD_NUMBER: _ClassVar[int]
    action: RecordRequest.Action
    skill: str
    tool: str
    note: str
    end_time: float
    def __init__(self, action: _Optional[_Union[RecordRequest.Action, str]] = ..., skill: _Optional[str] = ..., tool: _Optional[str] = ..., note: _Optional[str] = ..., end_time: _Optional[float] = ...) -> None: ...

class Gap(_message.Message):
    __slots__ = ("start", "duration")
    START_FIELD_NUMBER: _ClassVar[int]
    DURATION_FIELD_NUMBER: _ClassVar[int]
    start: float
    duration: float
    def __init__(self, start: _Optional[float] = ..., duration: _Optional[float] = ...) -> None: ...

class DemoQuality(_message.Message):
    __slots__ = ("n_received", "n_invalid", "n_duplicate", "n_out_of_order", "n_gaps", "max_gap", "gaps", "reasons", "n_missing_orientation", "note")
    class ReasonsEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: int
        def __init__(self, key: _Optional[str] = ..., value: _Optional[int] = ...) -> None: ...
    N_RECEIVED_FIELD_NUMBER: _ClassVar[int]
    N_INVALID_FIELD_NUMBER: _ClassVar[int]
    N_DUPLICATE_FIELD_NUMBER: _ClassVar[int]
    N_OUT_OF_ORDER_FIELD_NUMBER: _ClassVar[int]
    N_GAPS_FIELD_NUMBER: _ClassVar[int]
    MAX_GAP_FIELD_NUMBER: _ClassVar[int]
    GAPS_FIELD_NUMBER: _ClassVar[int]
    REASONS_FIELD_NUMBER: _ClassVar[int]
    N_MISSING_ORIENTATION_FIELD_NUMBER: _ClassVar[int]
    NOTE_FIELD_NUMBER: _ClassVar[int]
    n_received: int
    n_invalid: int
    n_duplicate: int
    n_out_of_order: int
    n_gaps: int
    max_gap: float
    gaps: _containers.RepeatedCompositeFieldContainer[Gap]
    reasons: _containers.ScalarMap[str, int]
    n_missing_orientation: int
    note: str
    def __init__(self, n_received: _Optional[int] = ..., n_invalid: _Optional[int] = ..., n_duplicate: _Optional[int] = ..., n_out_of_order: _Optional[int] = ..., n_gaps: _Optional[int] = ..., max_gap: _Optional[float] = ..., gaps: _Optional[_Iterable[_Union[Gap, _Mapping]]] = ..., reasons: _Optional[_Mapping[str, int]] = ..., n_missing_orientation: _Optional[int] = ..., note: _Optional[str] = ...) -> None: ...

class Demo(_message.Message):
    __slots__ = ("id", "skill", "tool", "state", "started", "ended", "n_samples", "duration", "quality", "note")
    ID_FIELD_NUMBER: _ClassVar[int]
    SKILL_FIELD_NUMBER: _ClassVar[int]
    TOOL_FIELD_NUMBER: _ClassVar[int]
    STATE_FIELD_NUMBER: _ClassVar[int]
    STARTED_FIELD_NUMBER: _ClassVar[int]
    ENDED_FIELD_NUMBER: _ClassVar[int]
    N_SAMPLES_FIELD_NUMBER: _ClassVar[int]
    DURATION_FIELD_NUMBER: _ClassVar[int]
    QUALITY_FIELD_NUMBER: _ClassVar[int]
    NOTE_FIELD_NUMBER: _ClassVar[int]
    id: int
    skill: str
    tool: str
    state: DemoState
    started: float
    ended: float
    n_samples: int
    duration: float
    quality: DemoQuality
    note: str
    def __init__(self, id: _Optional[int] = ..., skill: _Optional[str] = ..., tool: _Optional[str] = ..., state: _Optional[_Union[DemoState, str]] = ..., started: _Optional[float] = ..., ended: _Optional[float] = ..., n_samples: _Optional[int] = ..., duration: _Optional[float] = ..., quality: _Optional[_Union[DemoQuality, _Mapping]] = ..., note: _Optional[str] = ...) -> None: ...

class RecordReply(_message.Message):
    __slots__ = ("accepted", "demo_id", "state", "demo", "message")
    ACCEPTED_FIELD_NUMBER: _ClassVar[int]
    DEMO_ID_FIELD_NUMBER: _ClassVar[int]
    STATE_FIELD_NUMBER: _ClassVar[int]
    DEMO_FIELD_NUMBER: _ClassVar[int]
    MESSAGE_FIELD_NUMBER: _ClassVar[int]
    accepted: bool
    demo_id: int
    state: DemoState
    demo: Demo
    message: str
    def __init__(self, accepted: _Optional[bool] = ..., demo_id: _Optional[int] = ..., state: _Optional[_Union[DemoState, str]] = ..., demo: _Optional[_Union[Demo, _Mapping]] = ..., message: _Optional[str] = ...) -> None: ...

class DemoList(_message.Message):
    __slots__ = ("demos",)
    DEMOS_FIELD_NUMBER: _ClassVar[int]
    demos: _containers.RepeatedCompositeFieldContainer[Demo]
    def __init__(self, demos: _Optional[_Iterable[_Union[Demo, _Mapping]]] = ...) -> None: ...

class Trajectory(_message.Message):
    __slots__ = ("times", "positions", "orientations", "process_level")
    TIMES_FIELD_NUMBER: _ClassVar[int]
    POSITIONS_FIELD_NUMBER: _ClassVar[int]
    ORIENTATIONS_FIELD_NUMBER: _ClassVar[int]
    PROCESS_LEVEL_FIELD_NUMBER: _ClassVar[int]
    times: _containers.RepeatedScalarFieldContainer[float]
    positions: _containers.RepeatedScalarFieldContainer[float]
    orientations: _containers.RepeatedScalarFieldContainer[float]
    process_level: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, times: _Optional[_Iterable[float]] = ..., positions: _Optional[_Iterable[float]] = ..., orientations: _Optional[_Iterable[float]] = ..., process_level: _Optional[_Iterable[float]] = ...) -> None: ...

class KeyPoints(_message.Message):
    __slots__ = ("times", "positions")
    TIMES_FIELD_NUMBER: _ClassVar[int]
    POSITIONS_FIELD_NUMBER: _ClassVar[int]
    times: _containers.RepeatedScalarFieldContainer[float]
    positions: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, times: _Optional[_Iterable[float]] = ..., positions: _Optional[_Iterable[float]] = ...) -> None: ...

class ProcessSwitch(_message.Message):
    __slots__ = ("on", "time", "path_mm", "spread_mm", "n_demos")
    ON_FIELD_NUMBER: _ClassVar[int]
    TIME_FIELD_NUMBER: _ClassVar[int]
    PATH_MM_FIELD_NUMBER: _ClassVar[int]
    SPREAD_MM_FIELD_NUMBER: _ClassVar[int]
    N_DEMOS_FIELD_NUMBER: _ClassVar[int]
    on: bool
    time: float
    path_mm: float
    spread_mm: float
    n_demos: int
    def __init__(self, on: _Optional[bool] = ..., time: _Optional[float] = ..., path_mm: _Optional[float] = ..., spread_mm: _Optional[float] = ..., n_demos: _Optional[int] = ...) -> None: ...

class DemoKeyPoints(_message.Message):
    __slots__ = ("demo_id", "times")
    DEMO_ID_FIELD_NUMBER: _ClassVar[int]
    TIMES_FIELD_NUMBER: _ClassVar[int]
    demo_id: int
    times: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, demo_id: _Optional[int] = ..., times: _Optional[_Iterable[float]] = ...) -> None: ...

class ClassificationRate(_message.Message):
    __slots__ = ("per_demo", "mean", "std")
    PER_DEMO_FIELD_NUMBER: _ClassVar[int]
    MEAN_FIELD_NUMBER: _ClassVar[int]
    STD_FIELD_NUMBER: _ClassVar[int]
    per_demo: _containers.RepeatedScalarFieldContainer[float]
    mean: float
    std: float
    def __init__(self, per_demo: _Optional[_Iterable[float]] = ..., mean: _Optional[float] = ..., std: _Optional[float] = ...) -> None: ...

class LearnRequest(_message.Message):
    __slots__ = ("features", "task", "options", "demo_ids")
    class OptionsEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: str
        def __init__(self, key: _Optional[str] = ..., value: _Optional[str] = ...) -> None: ...
    FEATURES_FIELD_NUMBER: _ClassVar[int]
    TASK_FIELD_NUMBER: _ClassVar[int]
    OPTIONS_FIELD_NUMBER: _ClassVar[int]
    DEMO_IDS_FIELD_NUMBER: _ClassVar[int]
    features: str
    task: str
    options: _containers.ScalarMap[str, str]
    demo_ids: _containers.RepeatedScalarFieldContainer[int]
    def __init__(self, features: _Optional[str] = ..., task: _Optional[str] = ..., options: _Optional[_Mapping[str, str]] = ..., demo_ids: _Optional[_Iterable[int]] = ...) -> None: ...

class ExcludedDemo(_message.Message):
    __slots__ = ("demo_id", "name", "distance", "reason")
    DEMO_ID_FIELD_NUMBER: _ClassVar[int]
    NAME_FIELD_NUMBER: _ClassVar[int]
    DISTANCE_FIELD_NUMBER: _ClassVar[int]
    REASON_FIELD_NUMBER: _ClassVar[int]
    demo_id: int
    name: str
    distance: float
    reason: str
    def __init__(self, demo_id: _Optional[int] = ..., name: _Optional[str] = ..., distance: _Optional[float] = ..., reason: _Optional[str] = ...) -> None: ...

class LearnReport(_message.Message):
    __slots__ = ("skill", "version", "features", "n_demos", "n_keypoints", "n_states", "crf", "hmm", "reference_demo", "demo_ids", "keypoints", "seconds", "warnings", "elapsed", "task", "used_demo_ids", "excluded_demos", "n_clusters", "placed_keypoints", "reference_demo_id", "process_switches", "process_demos", "process_spread_mm")
    class SecondsEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: float
        def __init__(self, key: _Optional[str] = ..., value: _Optional[float] = ...) -> None: ...
    SKILL_FIELD_NUMBER: _ClassVar[int]
    VERSION_FIELD_NUMBER: _ClassVar[int]
    FEATURES_FIELD_NUMBER: _ClassVar[int]
    N_DEMOS_FIELD_NUMBER: _ClassVar[int]
    N_KEYPOINTS_FIELD_NUMBER: _ClassVar[int]
    N_STATES_FIELD_NUMBER: _ClassVar[int]
    CRF_FIELD_NUMBER: _ClassVar[int]
    HMM_FIELD_NUMBER: _ClassVar[int]
    REFERENCE_DEMO_FIELD_NUMBER: _ClassVar[int]
    DEMO_IDS_FIELD_NUMBER: _ClassVar[int]
    KEYPOINTS_FIELD_NUMBER: _ClassVar[int]
    SECONDS_FIELD_NUMBER: _ClassVar[int]
    WARNINGS_FIELD_NUMBER: _ClassVar[int]
    ELAPSED_FIELD_NUMBER: _ClassVar[int]
    TASK_FIELD_NUMBER: _ClassVar[int]
    USED_DEMO_IDS_FIELD_NUMBER: _ClassVar[int]
    EXCLUDED_DEMOS_FIELD_NUMBER: _ClassVar[int]
    N_CLUSTERS_FIELD_NUMBER: _ClassVar[int]
    PLACED_KEYPOINTS_FIELD_NUMBER: _ClassVar[int]
    REFERENCE_DEMO_ID_FIELD_NUMBER: _ClassVar[int]
    PROCESS_SWITCHES_FIELD_NUMBER: _ClassVar[int]
    PROCESS_DEMOS_FIELD_NUMBER: _ClassVar[int]
    PROCESS_SPREAD_MM_FIELD_NUMBER: _ClassVar[int]
    skill: str
    version: int
    features: str
    n_demos: int
    n_keypoints: int
    n_states: int
    crf: ClassificationRate
    hmm: ClassificationRate
    reference_demo: int
    demo_ids: _containers.RepeatedScalarFieldContainer[int]
    keypoints: _containers.RepeatedCompositeFieldContainer[DemoKeyPoints]
    seconds: _containers.ScalarMap[str, float]
    warnings: _containers.RepeatedScalarFieldContainer[str]
    elapsed: float
    task: str
    used_demo_ids: _containers.RepeatedScalarFieldContainer[int]
    excluded_demos: _containers.RepeatedCompositeFieldContainer[ExcludedDemo]
    n_clusters: int
    placed_keypoints: int
    reference_demo_id: int
    process_switches: _containers.RepeatedCompositeFieldContainer[ProcessSwitch]
    process_demos: int
    process_spread_mm: float
    def __init__(self, skill: _Optional[str] = ..., version: _Optional[int] = ..., features: _Optional[str] = ..., n_demos: _Optional[int] = ..., n_keypoints: _Optional[int] = ..., n_states: _Optional[int] = ..., crf: _Optional[_Union[ClassificationRate, _Mapping]] = ..., hmm: _Optional[_Union[ClassificationRate, _Mapping]] = ..., reference_demo: _Optional[int] = ..., demo_ids: _Optional[_Iterable[int]] = ..., keypoints: _Optional[_Iterable[_Union[DemoKeyPoints, _Mapping]]] = ..., seconds: _Optional[_Mapping[str, float]] = ..., warnings: _Optional[_Iterable[str]] = ..., elapsed: _Optional[float] = ..., task: _Optional[str] = ..., used_demo_ids: _Optional[_Iterable[int]] = ..., excluded_demos: _Optional[_Iterable[_Union[ExcludedDemo, _Mapping]]] = ..., n_clusters: _Optional[int] = ..., placed_keypoints: _Optional[int] = ..., reference_demo_id: _Optional[int] = ..., process_switches: _Optional[_Iterable[_Union[ProcessSwitch, _Mapping]]] = ..., process_demos: _Optional[int] = ..., process_spread_mm: _Optional[float] = ...) -> None: ...

class SkillSummary(_message.Message):
    __slots__ = ("name", "version", "created", "demo_ids", "features", "crf_mean", "crf_std", "n_versions", "duration", "n_keypoints", "copied_from")
    NAME_FIELD_NUMBER: _ClassVar[int]
    VERSION_FIELD_NUMBER: _ClassVar[int]
    CREATED_FIELD_NUMBER: _ClassVar[int]
    DEMO_IDS_FIELD_NUMBER: _ClassVar[int]
    FEATURES_FIELD_NUMBER: _ClassVar[int]
    CRF_MEAN_FIELD_NUMBER: _ClassVar[int]
    CRF_STD_FIELD_NUMBER: _ClassVar[int]
    N_VERSIONS_FIELD_NUMBER: _ClassVar[int]
    DURATION_FIELD_NUMBER: _ClassVar[int]
    N_KEYPOINTS_FIELD_NUMBER: _ClassVar[int]
    COPIED_FROM_FIELD_NUMBER: _ClassVar[int]
    name: str
    version: int
    created: float
    demo_ids: _containers.RepeatedScalarFieldContainer[int]
    features: str
    crf_mean: float
    crf_std: float
    n_versions: int
    duration: float
    n_keypoints: int
    copied_from: str
    def __init__(self, name: _Optional[str] = ..., version: _Optional[int] = ..., created: _Optional[float] = ..., demo_ids: _Optional[_Iterable[int]] = ..., features: _Optional[str] = ..., crf_mean: _Optional[float] = ..., crf_std: _Optional[float] = ..., n_versions: _Optional[int] = ..., duration: _Optional[float] = ..., n_keypoints: _Optional[int] = ..., copied_from: _Optional[str] = ...) -> None: ...

class SkillList(_message.Message):
    __slots__ = ("skills",)
    SKILLS_FIELD_NUMBER: _ClassVar[int]
    skills: _containers.RepeatedCompositeFieldContainer[SkillSummary]
    def __init__(self, skills: _Optional[_Iterable[_Union[SkillSummary, _Mapping]]] = ...) -> None: ...

class Skill(_message.Message):
    __slots__ = ("summary", "report", "trajectory", "keypoints", "provenance")
    SUMMARY_FIELD_NUMBER: _ClassVar[int]
    REPORT_FIELD_NUMBER: _ClassVar[int]
    TRAJECTORY_FIELD_NUMBER: _ClassVar[int]
    KEYPOINTS_FIELD_NUMBER: _ClassVar[int]
    PROVENANCE_FIELD_NUMBER: _ClassVar[int]
    summary: SkillSummary
    report: LearnReport
    trajectory: Trajectory
    keypoints: KeyPoints
    provenance: SkillProvenance
    def __init__(self, summary: _Optional[_Union[SkillSummary, _Mapping]] = ..., report: _Optional[_Union[LearnReport, _Mapping]] = ..., trajectory: _Optional[_Union[Trajectory, _Mapping]] = ..., keypoints: _Optional[_Union[KeyPoints, _Mapping]] = ..., provenance: _Optional[_Union[SkillProvenance, _Mapping]] = ...) -> None: ...

class SkillProvenance(_message.Message):
    __slots__ = ("source_cell", "source_name", "source_version", "source_created", "source_calibration_version", "source_base_T_tracker", "copied")
    SOURCE_CELL_FIELD_NUMBER: _ClassVar[int]
    SOURCE_NAME_FIELD_NUMBER: _ClassVar[int]
    SOURCE_VERSION_FIELD_NUMBER: _ClassVar[int]
    SOURCE_CREATED_FIELD_NUMBER: _ClassVar[int]
    SOURCE_CALIBRATION_VERSION_FIELD_NUMBER: _ClassVar[int]
    SOURCE_BASE_T_TRACKER_FIELD_NUMBER: _ClassVar[int]
    COPIED_FIELD_NUMBER: _ClassVar[int]
    source_cell: str
    source_name: str
    source_version: int
    source_created: float
    source_calibration_version: int
    source_base_T_tracker: Pose
    copied: float
    def __init__(self, source_cell: _Optional[str] = ..., source_name: _Optional[str] = ..., source_version: _Optional[int] = ..., source_created: _Optional[float] = ..., source_calibration_version: _Optional[int] = ..., source_base_T_tracker: _Optional[_Union[Pose, _Mapping]] = ..., copied: _Optional[float] = ...) -> None: ...

class SkillCopyRequest(_message.Message):
    __slots__ = ("skill", "provenance", "dry_run")
    SKILL_FIELD_NUMBER: _ClassVar[int]
    PROVENANCE_FIELD_NUMBER: _ClassVar[int]
    DRY_RUN_FIELD_NUMBER: _ClassVar[int]
    skill: Skill
    provenance: SkillProvenance
    dry_run: bool
    def __init__(self, skill: _Optional[_Union[Skill, _Mapping]] = ..., provenance: _Optional[_Union[SkillProvenance, _Mapping]] = ..., dry_run: _Optional[bool] = ...) -> None: ...

class SkillCopyReply(_message.Message):
    __slots__ = ("accepted", "reason", "version", "failing_waypoint", "failing_pose", "failing_time", "failing_segment", "calibration_version", "planned_duration")
    ACCEPTED_FIELD_NUMBER: _ClassVar[int]
    REASON_FIELD_NUMBER: _ClassVar[int]
    VERSION_FIELD_NUMBER: _ClassVar[int]
    FAILING_WAYPOINT_FIELD_NUMBER: _ClassVar[int]
    FAILING_POSE_FIELD_NUMBER: _ClassVar[int]
    FAILING_TIME_FIELD_NUMBER: _ClassVar[int]
    FAILING_SEGMENT_FIELD_NUMBER: _ClassVar[int]
    CALIBRATION_VERSION_FIELD_NUMBER: _ClassVar[int]
    PLANNED_DURATION_FIELD_NUMBER: _ClassVar[int]
    accepted: bool
    reason: str
    version: int
    failing_waypoint: int
    failing_pose: Pose
    failing_time: float
    failing_segment: str
    calibration_version: int
    planned_duration: float
    def __init__(self, accepted: _Optional[bool] = ..., reason: _Optional[str] = ..., version: _Optional[int] = ..., failing_waypoint: _Optional[int] = ..., failing_pose: _Optional[_Union[Pose, _Mapping]] = ..., failing_time: _Optional[float] = ..., failing_segment: _Optional[str] = ..., calibration_version: _Optional[int] = ..., planned_duration: _Optional[float] = ...) -> None: ...

class ExecuteRequest(_message.Message):
    __slots__ = ("skill", "version", "speed_scale", "robot")
    SKILL_FIELD_NUMBER: _ClassVar[int]
    VERSION_FIELD_NUMBER: _ClassVar[int]
    SPEED_SCALE_FIELD_NUMBER: _ClassVar[int]
    ROBOT_FIELD_NUMBER: _ClassVar[int]
    skill: str
    version: int
    speed_scale: float
    robot: str
    def __init__(self, skill: _Optional[str] = ..., version: _Optional[int] = ..., speed_scale: _Optional[float] = ..., robot: _Optional[str] = ...) -> None: ...

class ExecuteReply(_message.Message):
    __slots__ = ("accepted", "planned_duration", "reason", "failing_waypoint", "failing_pose", "version", "calibration_version")
    ACCEPTED_FIELD_NUMBER: _ClassVar[int]
    PLANNED_DURATION_FIELD_NUMBER: _ClassVar[int]
    REASON_FIELD_NUMBER: _ClassVar[int]
    FAILING_WAYPOINT_FIELD_NUMBER: _ClassVar[int]
    FAILING_POSE_FIELD_NUMBER: _ClassVar[int]
    VERSION_FIELD_NUMBER: _ClassVar[int]
    CALIBRATION_VERSION_FIELD_NUMBER: _ClassVar[int]
    accepted: bool
    planned_duration: float
    reason: str
    failing_waypoint: int
    failing_pose: Pose
    version: int
    calibration_version: int
    def __init__(self, accepted: _Optional[bool] = ..., planned_duration: _Optional[float] = ..., reason: _Optional[str] = ..., failing_waypoint: _Optional[int] = ..., failing_pose: _Optional[_Union[Pose, _Mapping]] = ..., version: _Optional[int] = ..., calibration_version: _Optional[int] = ...) -> None: ...

class StopRequest(_message.Message):
    __slots__ = ("reason", "robot")
    REASON_FIELD_NUMBER: _ClassVar[int]
    ROBOT_FIELD_NUMBER: _ClassVar[int]
    reason: str
    robot: str
    def __init__(self, reason: _Optional[str] = ..., robot: _Optional[str] = ...) -> None: ...

class StopReply(_message.Message):
    __slots__ = ("accepted", "stop_duration", "reason")
    ACCEPTED_FIELD_NUMBER: _ClassVar[int]
    STOP_DURATION_FIELD_NUMBER: _ClassVar[int]
    REASON_FIELD_NUMBER: _ClassVar[int]
    accepted: bool
    stop_duration: float
    reason: str
    def __init__(self, accepted: _Optional[bool] = ..., stop_duration: _Optional[float] = ..., reason: _Optional[str] = ...) -> None: ...

class JointSetpoint(_message.Message):
    __slots__ = ("sequence", "time", "joint_names", "q", "qd", "qdd")
    SEQUENCE_FIELD_NUMBER: _ClassVar[int]
    TIME_FIELD_NUMBER: _ClassVar[int]
    JOINT_NAMES_FIELD_NUMBER: _ClassVar[int]
    Q_FIELD_NUMBER: _ClassVar[int]
    QD_FIELD_NUMBER: _ClassVar[int]
    QDD_FIELD_NUMBER: _ClassVar[int]
    sequence: int
    time: float
    joint_names: _containers.RepeatedScalarFieldContainer[str]
    q: _containers.RepeatedScalarFieldContainer[float]
    qd: _containers.RepeatedScalarFieldContainer[float]
    qdd: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, sequence: _Optional[int] = ..., time: _Optional[float] = ..., joint_names: _Optional[_Iterable[str]] = ..., q: _Optional[_Iterable[float]] = ..., qd: _Optional[_Iterable[float]] = ..., qdd: _Optional[_Iterable[float]] = ...) -> None: ...

class ProcessCommand(_message.Message):
    __slots__ = ("sequence", "time", "on", "level", "lead_time", "skill_start_sequence", "reason")
    SEQUENCE_FIELD_NUMBER: _ClassVar[int]
    TIME_FIELD_NUMBER: _ClassVar[int]
    ON_FIELD_NUMBER: _ClassVar[int]
    LEVEL_FIELD_NUMBER: _ClassVar[int]
    LEAD_TIME_FIELD_NUMBER: _ClassVar[int]
    SKILL_START_SEQUENCE_FIELD_NUMBER: _ClassVar[int]
    REASON_FIELD_NUMBER: _ClassVar[int]
    sequence: int
    time: float
    on: bool
    level: float
    lead_time: float
    skill_start_sequence: int
    reason: str
    def __init__(self, sequence: _Optional[int] = ..., time: _Optional[float] = ..., on: _Optional[bool] = ..., level: _Optional[float] = ..., lead_time: _Optional[float] = ..., skill_start_sequence: _Optional[int] = ..., reason: _Optional[str] = ...) -> None: ...

class JointState(_message.Message):
    __slots__ = ("time", "joint_names", "q", "qd", "sequence", "driver_id", "fault")
    TIME_FIELD_NUMBER: _ClassVar[int]
    JOINT_NAMES_FIELD_NUMBER: _ClassVar[int]
    Q_FIELD_NUMBER: _ClassVar[int]
    QD_FIELD_NUMBER: _ClassVar[int]
    SEQUENCE_FIELD_NUMBER: _ClassVar[int]
    DRIVER_ID_FIELD_NUMBER: _ClassVar[int]
    FAULT_FIELD_NUMBER: _ClassVar[int]
    time: float
    joint_names: _containers.RepeatedScalarFieldContainer[str]
    q: _containers.RepeatedScalarFieldContainer[float]
    qd: _containers.RepeatedScalarFieldContainer[float]
    sequence: int
    driver_id: str
    fault: str
    def __init__(self, time: _Optional[float] = ..., joint_names: _Optional[_Iterable[str]] = ..., q: _Optional[_Iterable[float]] = ..., qd: _Optional[_Iterable[float]] = ..., sequence: _Optional[int] = ..., driver_id: _Optional[str] = ..., fault: _Optional[str] = ...) -> None: ...

class MoveRequest(_message.Message):
    __slots__ = ("q", "speed_fraction", "robot")
    Q_FIELD_NUMBER: _ClassVar[int]
    SPEED_FRACTION_FIELD_NUMBER: _ClassVar[int]
    ROBOT_FIELD_NUMBER: _ClassVar[int]
    q: _containers.RepeatedScalarFieldContainer[float]
    speed_fraction: float
    robot: str
    def __init__(self, q: _Optional[_Iterable[float]] = ..., speed_fraction: _Optional[float] = ..., robot: _Optional[str] = ...) -> None: ...

class CalibrationPose(_message.Message):
    __slots__ = ("q", "tracker_T_marker", "n_samples", "spread_mm")
    Q_FIELD_NUMBER: _ClassVar[int]
    TRACKER_T_MARKER_FIELD_NUMBER: _ClassVar[int]
    N_SAMPLES_FIELD_NUMBER: _ClassVar[int]
    SPREAD_MM_FIELD_NUMBER: _ClassVar[int]
    q: _containers.RepeatedScalarFieldContainer[float]
    tracker_T_marker: Pose
    n_samples: int
    spread_mm: float
    def __init__(self, q: _Optional[_Iterable[float]] = ..., tracker_T_marker: _Optional[_Union[Pose, _Mapping]] = ..., n_samples: _Optional[int] = ..., spread_mm: _Optional[float] = ...) -> None: ...

class CalibrationRequest(_message.Message):
    __slots__ = ("poses", "robot", "marker", "dry_run", "max_position_residual_mm", "max_rotation_residual_deg", "remeasure_suspect")
    POSES_FIELD_NUMBER: _ClassVar[int]
    ROBOT_FIELD_NUMBER: _ClassVar[int]
    MARKER_FIELD_NUMBER: _ClassVar[int]
    DRY_RUN_FIELD_NUMBER: _ClassVar[int]
    MAX_POSITION_RESIDUAL_MM_FIELD_NUMBER: _ClassVar[int]
    MAX_ROTATION_RESIDUAL_DEG_FIELD_NUMBER: _ClassVar[int]
    REMEASURE_SUSPECT_FIELD_NUMBER: _ClassVar[int]
    poses: _containers.RepeatedCompositeFieldContainer[CalibrationPose]
    robot: str
    marker: str
    dry_run: bool
    max_position_residual_mm: float
    max_rotation_residual_deg: float
    remeasure_suspect: bool
    def __init__(self, poses: _Optional[_Iterable[_Union[CalibrationPose, _Mapping]]] = ..., robot: _Optional[str] = ..., marker: _Optional[str] = ..., dry_run: _Optional[bool] = ..., max_position_residual_mm: _Optional[float] = ..., max_rotation_residual_deg: _Optional[float] = ..., remeasure_suspect: _Optional[bool] = ...) -> None: ...

class CalibrationResidual(_message.Message):
    __slots__ = ("position_mm", "rotation_deg", "loo_position_mm", "loo_rotation_deg")
    POSITION_MM_FIELD_NUMBER: _ClassVar[int]
    ROTATION_DEG_FIELD_NUMBER: _ClassVar[int]
    LOO_POSITION_MM_FIELD_NUMBER: _ClassVar[int]
    LOO_ROTATION_DEG_FIELD_NUMBER: _ClassVar[int]
    position_mm: float
    rotation_deg: float
    loo_position_mm: float
    loo_rotation_deg: float
    def __init__(self, position_mm: _Optional[float] = ..., rotation_deg: _Optional[float] = ..., loo_position_mm: _Optional[float] = ..., loo_rotation_deg: _Optional[float] = ...) -> None: ...

class Calibration(_message.Message):
    __slots__ = ("version", "created", "robot", "marker", "base_T_tracker", "flange_T_marker", "residuals", "worst_pose", "rms_position_mm", "max_position_mm", "max_rotation_deg", "loo_max_position_mm", "loo_max_rotation_deg", "axis_spread", "n_poses", "left_out", "left_out_reasons")
    VERSION_FIELD_NUMBER: _ClassVar[int]
    CREATED_FIELD_NUMBER: _ClassVar[int]
    ROBOT_FIELD_NUMBER: _ClassVar[int]
    MARKER_FIELD_NUMBER: _ClassVar[int]
    BASE_T_TRACKER_FIELD_NUMBER: _ClassVar[int]
    FLANGE_T_MARKER_FIELD_NUMBER: _ClassVar[int]
    RESIDUALS_FIELD_NUMBER: _ClassVar[int]
    WORST_POSE_FIELD_NUMBER: _ClassVar[int]
    RMS_POSITION_MM_FIELD_NUMBER: _ClassVar[int]
    MAX_POSITION_MM_FIELD_NUMBER: _ClassVar[int]
    MAX_ROTATION_DEG_FIELD_NUMBER: _ClassVar[int]
    LOO_MAX_POSITION_MM_FIELD_NUMBER: _ClassVar[int]
    LOO_MAX_ROTATION_DEG_FIELD_NUMBER: _ClassVar[int]
    AXIS_SPREAD_FIELD_NUMBER: _ClassVar[int]
    N_POSES_FIELD_NUMBER: _ClassVar[int]
    LEFT_OUT_FIELD_NUMBER: _ClassVar[int]
    LEFT_OUT_REASONS_FIELD_NUMBER: _ClassVar[int]
    version: int
    created: float
    robot: str
    marker: str
    base_T_tracker: Pose
    flange_T_marker: Pose
    residuals: _containers.RepeatedCompositeFieldContainer[CalibrationResidual]
    worst_pose: int
    rms_position_mm: float
    max_position_mm: float
    max_rotation_deg: float
    loo_max_position_mm: float
    loo_max_rotation_deg: float
    axis_spread: float
    n_poses: int
    left_out: _containers.RepeatedScalarFieldContainer[int]
    left_out_reasons: _containers.RepeatedScalarFieldContainer[str]
    def __init__(self, version: _Optional[int] = ..., created: _Optional[float] = ..., robot: _Optional[str] = ..., marker: _Optional[str] = ..., base_T_tracker: _Optional[_Union[Pose, _Mapping]] = ..., flange_T_marker: _Optional[_Union[Pose, _Mapping]] = ..., residuals: _Optional[_Iterable[_Union[CalibrationResidual, _Mapping]]] = ..., worst_pose: _Optional[int] = ..., rms_position_mm: _Optional[float] = ..., max_position_mm: _Optional[float] = ..., max_rotation_deg: _Optional[float] = ..., loo_max_position_mm: _Optional[float] = ..., loo_max_rotation_deg: _Optional[float] = ..., axis_spread: _Optional[float] = ..., n_poses: _Optional[int] = ..., left_out: _Optional[_Iterable[int]] = ..., left_out_reasons: _Optional[_Iterable[str]] = ...) -> None: ...

class CalibrationReply(_message.Message):
    __slots__ = ("accepted", "reason", "kind", "calibration", "pose")
    ACCEPTED_FIELD_NUMBER: _ClassVar[int]
    REASON_FIELD_NUMBER: _ClassVar[int]
    KIND_FIELD_NUMBER: _ClassVar[int]
    CALIBRATION_FIELD_NUMBER: _ClassVar[int]
    POSE_FIELD_NUMBER: _ClassVar[int]
    accepted: bool
    reason: str
    kind: str
    calibration: Calibration
    pose: int
    def __init__(self, accepted: _Optional[bool] = ..., reason: _Optional[str] = ..., kind: _Optional[str] = ..., calibration: _Optional[_Union[Calibration, _Mapping]] = ..., pose: _Optional[int] = ...) -> None: ...

class Event(_message.Message):
    __slots__ = ("time", "level", "source", "kind", "message", "details")
    class Level(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
        __slots__ = ()
        LEVEL_UNSPECIFIED: _ClassVar[Event.Level]
        DEBUG: _ClassVar[Event.Level]
        INFO: _ClassVar[Event.Level]
        WARNING: _ClassVar[Event.Level]
        ERROR: _ClassVar[Event.Level]
    LEVEL_UNSPECIFIED: Event.Level
    DEBUG: Event.Level
    INFO: Event.Level
    WARNING: Event.Level
    ERROR: Event.Level
    class DetailsEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: str
        def __init__(self, key: _Optional[str] = ..., value: _Optional[str] = ...) -> None: ...
    TIME_FIELD_NUMBER: _ClassVar[int]
    LEVEL_FIELD_NUMBER: _ClassVar[int]
    SOURCE_FIELD_NUMBER: _ClassVar[int]
    KIND_FIELD_NUMBER: _ClassVar[int]
    MESSAGE_FIELD_NUMBER: _ClassVar[int]
    DETAILS_FIELD_NUMBER: _ClassVar[int]
    time: float
    level: Event.Level
    source: str
    kind: str
    message: str
    details: _containers.ScalarMap[str, str]
    def __init__(self, time: _Optional[float] = ..., level: _Optional[_Union[Event.Level, str]] = ..., source: _Optional[str] = ..., kind: _Optional[str] = ..., message: _Optional[str] = ..., details: _Optional[_Mapping[str, str]] = ...) -> None: ...

class RecordingStatus(_message.Message):
    __slots__ = ("tool", "skill", "demo_id", "n_samples", "n_rejected")
    TOOL_FIELD_NUMBER: _ClassVar[int]
    SKILL_FIELD_NUMBER: _ClassVar[int]
    DEMO_ID_FIELD_NUMBER: _ClassVar[int]
    N_SAMPLES_FIELD_NUMBER: _ClassVar[int]
    N_REJECTED_FIELD_NUMBER: _ClassVar[int]
    tool: str
    skill: str
    demo_id: int
    n_samples: int
    n_rejected: int
    def __init__(self, tool: _Optional[str] = ..., skill: _Optional[str] = ..., demo_id: _Optional[int] = ..., n_samples: _Optional[int] = ..., n_rejected: _Optional[int] = ...) -> None: ...

class LearnJobStatus(_message.Message):
    __slots__ = ("skill", "started", "stage")
    SKILL_FIELD_NUMBER: _ClassVar[int]
    STARTED_FIELD_NUMBER: _ClassVar[int]
    STAGE_FIELD_NUMBER: _ClassVar[int]
    skill: str
    started: float
    stage: str
    def __init__(self, skill: _Optional[str] = ..., started: _Optional[float] = ..., stage: _Optional[str] = ...) -> None: ...

class ComponentStatus(_message.Message):
    __slots__ = ("name", "details")
    class DetailsEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: str
        def __init__(self, key: _Optional[str] = ..., value: _Optional[str] = ...) -> None: ...
    NAME_FIELD_NUMBER: _ClassVar[int]
    DETAILS_FIELD_NUMBER: _ClassVar[int]
    name: str
    details: _containers.ScalarMap[str, str]
    def __init__(self, name: _Optional[str] = ..., details: _Optional[_Mapping[str, str]] = ...) -> None: ...

class ServiceStatus(_message.Message):
    __slots__ = ("cell", "prefix", "version", "zid", "started", "uptime", "data_dir", "listen", "connect", "peers", "routers", "recordings", "learning", "n_demos", "n_skills", "components", "counters")
    class CountersEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: int
        def __init__(self, key: _Optional[str] = ..., value: _Optional[int] = ...) -> None: ...
    CELL_FIELD_NUMBER: _ClassVar[int]
    PREFIX_FIELD_NUMBER: _ClassVar[int]
    VERSION_FIELD_NUMBER: _ClassVar[int]
    ZID_FIELD_NUMBER: _ClassVar[int]
    STARTED_FIELD_NUMBER: _ClassVar[int]
    UPTIME_FIELD_NUMBER: _ClassVar[int]
    DATA_DIR_FIELD_NUMBER: _ClassVar[int]
    LISTEN_FIELD_NUMBER: _ClassVar[int]
    CONNECT_FIELD_NUMBER: _ClassVar[int]
    PEERS_FIELD_NUMBER: _ClassVar[int]
    ROUTERS_FIELD_NUMBER: _ClassVar[int]
    RECORDINGS_FIELD_NUMBER: _ClassVar[int]
    LEARNING_FIELD_NUMBER: _ClassVar[int]
    N_DEMOS_FIELD_NUMBER: _ClassVar[int]
    N_SKILLS_FIELD_NUMBER: _ClassVar[int]
    COMPONENTS_FIELD_NUMBER: _ClassVar[int]
    COUNTERS_FIELD_NUMBER: _ClassVar[int]
    cell: str
    prefix: str
    version: str
    zid: str
    started: float
    uptime: float
    data_dir: str
    listen: _containers.RepeatedScalarFieldContainer[str]
    connect: _containers.RepeatedScalarFieldContainer[str]
    peers: _containers.RepeatedScalarFieldContainer[str]
    routers: _containers.RepeatedScalarFieldContainer[str]
    recordings: _containers.RepeatedCompositeFieldContainer[RecordingStatus]
    learning: _containers.RepeatedCompositeFieldContainer[LearnJobStatus]
    n_demos: int
    n_skills: int
    components: _containers.RepeatedCompositeFieldContainer[ComponentStatus]
    counters: _containers.ScalarMap[str, int]
    def __init__(self, cell: _Optional[str] = ..., prefix: _Optional[str] = ..., version: _Optional[str] = ..., zid: _Optional[str] = ..., started: _Optional[float] = ..., uptime: _Optional[float] = ..., data_dir: _Optional[str] = ..., listen: _Optional[_Iterable[str]] = ..., connect: _Optional[_Iterable[str]] = ..., peers: _Optional[_Iterable[str]] = ..., routers: _Optional[_Iterable[str]] = ..., recordings: _Optional[_Iterable[_Union[RecordingStatus, _Mapping]]] = ..., learning: _Optional[_Iterable[_Union[LearnJobStatus, _Mapping]]] = ..., n_demos: _Optional[int] = ..., n_skills: _Optional[int] = ..., components: _Optional[_Iterable[_Union[ComponentStatus, _Mapping]]] = ..., counters: _Optional[_Mapping[str, int]] = ...) -> None: ...

class ErrorReply(_message.Message):
    __slots__ = ("code", "message", "key", "details")
    class Code(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
        __slots__ = ()
        CODE_UNSPECIFIED: _ClassVar[ErrorReply.Code]
        BAD_REQUEST: _ClassVar[ErrorReply.Code]
        NOT_FOUND: _ClassVar[ErrorReply.Code]
        BUSY: _ClassVar[ErrorReply.Code]
        FAILED: _ClassVar[ErrorReply.Code]
        UNAVAILABLE: _ClassVar[ErrorReply.Code]
        INTERNAL: _ClassVar[ErrorReply.Code]
    CODE_UNSPECIFIED: ErrorReply.Code
    BAD_REQUEST: ErrorReply.Code
    NOT_FOUND: ErrorReply.Code
    BUSY: ErrorReply.Code
    FAILED: ErrorReply.Code
    UNAVAILABLE: ErrorReply.Code
    INTERNAL: ErrorReply.Code
    class DetailsEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: str
        def __init__(self, key: _Optional[str] = ..., value: _Optional[str] = ...) -> None: ...
    CODE_FIELD_NUMBER: _ClassVar[int]
    MESSAGE_FIELD_NUMBER: _ClassVar[int]
    KEY_FIELD_NUMBER: _ClassVar[int]
    DETAILS_FIELD_NUMBER: _ClassVar[int]
    code: ErrorReply.Code
    message: str
    key: str
    details: _containers.ScalarMap[str, str]
    def __init__(self, code: _Optional[_Union[ErrorReply.Code, str]] = ..., message: _Optional[str] = ..., key: _Optional[str] = ..., details: _Optional[_Mapping[str, str]] = ...) -> None: ...
