from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class RobotMode(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    ROBOT_MODE_UNSPECIFIED: _ClassVar[RobotMode]
    ROBOT_MODE_IDLE: _ClassVar[RobotMode]
    ROBOT_MODE_BUSY: _ClassVar[RobotMode]
    ROBOT_MODE_FREE: _ClassVar[RobotMode]
    ROBOT_MODE_INTERRUPTED: _ClassVar[RobotMode]
    ROBOT_MODE_FAILED: _ClassVar[RobotMode]
    ROBOT_MODE_DECOMMISSIONED: _ClassVar[RobotMode]

class MotionState(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    MOTION_STATE_UNSPECIFIED: _ClassVar[MotionState]
    MOTION_STATE_STOPPED: _ClassVar[MotionState]
    MOTION_STATE_WAITING: _ClassVar[MotionState]
    MOTION_STATE_MOVING: _ClassVar[MotionState]
    MOTION_STATE_LIFTING: _ClassVar[MotionState]
    MOTION_STATE_SETTING_DOWN: _ClassVar[MotionState]
    MOTION_STATE_SAFETY_STOP: _ClassVar[MotionState]
    MOTION_STATE_BLOCKED: _ClassVar[MotionState]

class HumanActivity(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    HUMAN_ACTIVITY_UNSPECIFIED: _ClassVar[HumanActivity]
    HUMAN_ACTIVITY_IDLE: _ClassVar[HumanActivity]
    HUMAN_ACTIVITY_WALKING: _ClassVar[HumanActivity]
    HUMAN_ACTIVITY_DWELLING: _ClassVar[HumanActivity]
    HUMAN_ACTIVITY_STOPPED: _ClassVar[HumanActivity]
    HUMAN_ACTIVITY_WAITING: _ClassVar[HumanActivity]

class StepAction(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    STEP_ACTION_UNSPECIFIED: _ClassVar[StepAction]
    STEP_ACTION_MOVE: _ClassVar[StepAction]
    STEP_ACTION_LIFT: _ClassVar[StepAction]
    STEP_ACTION_SET_DOWN: _ClassVar[StepAction]
    STEP_ACTION_HOLD: _ClassVar[StepAction]

class RobotCommandKind(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    ROBOT_COMMAND_KIND_UNSPECIFIED: _ClassVar[RobotCommandKind]
    ROBOT_COMMAND_KIND_STOP: _ClassVar[RobotCommandKind]
    ROBOT_COMMAND_KIND_INTERRUPT: _ClassVar[RobotCommandKind]
    ROBOT_COMMAND_KIND_DECOMMISSION: _ClassVar[RobotCommandKind]
    ROBOT_COMMAND_KIND_RECOMMISSION: _ClassVar[RobotCommandKind]

class InstructionKind(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    INSTRUCTION_KIND_UNSPECIFIED: _ClassVar[InstructionKind]
    INSTRUCTION_KIND_FOLLOW: _ClassVar[InstructionKind]
    INSTRUCTION_KIND_STOP: _ClassVar[InstructionKind]
    INSTRUCTION_KIND_RESUME: _ClassVar[InstructionKind]
    INSTRUCTION_KIND_WAIT: _ClassVar[InstructionKind]

class OrderStatusCode(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    ORDER_STATUS_CODE_UNSPECIFIED: _ClassVar[OrderStatusCode]
    ORDER_STATUS_CODE_QUEUED: _ClassVar[OrderStatusCode]
    ORDER_STATUS_CODE_ASSIGNED: _ClassVar[OrderStatusCode]
    ORDER_STATUS_CODE_FETCHING: _ClassVar[OrderStatusCode]
    ORDER_STATUS_CODE_DELIVERING: _ClassVar[OrderStatusCode]
    ORDER_STATUS_CODE_AT_STATION: _ClassVar[OrderStatusCode]
    ORDER_STATUS_CODE_RETURNING: _ClassVar[OrderStatusCode]
    ORDER_STATUS_CODE_DONE: _ClassVar[OrderStatusCode]
    ORDER_STATUS_CODE_FAILED: _ClassVar[OrderStatusCode]
    ORDER_STATUS_CODE_CANCELLED: _ClassVar[OrderStatusCode]

class AssignmentKind(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    ASSIGNMENT_KIND_UNSPECIFIED: _ClassVar[AssignmentKind]
    ASSIGNMENT_KIND_PICK: _ClassVar[AssignmentKind]
    ASSIGNMENT_KIND_MAINTENANCE: _ClassVar[AssignmentKind]

class ReplanCause(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    REPLAN_CAUSE_UNSPECIFIED: _ClassVar[ReplanCause]
    REPLAN_CAUSE_NEW_JOB: _ClassVar[ReplanCause]
    REPLAN_CAUSE_DELAY: _ClassVar[ReplanCause]
    REPLAN_CAUSE_HUMAN_PLAN: _ClassVar[ReplanCause]
    REPLAN_CAUSE_HIR: _ClassVar[ReplanCause]
    REPLAN_CAUSE_SAFETY_REGION: _ClassVar[ReplanCause]
    REPLAN_CAUSE_FAILED_RETRY: _ClassVar[ReplanCause]
    REPLAN_CAUSE_EVASION: _ClassVar[ReplanCause]
    REPLAN_CAUSE_RESTART: _ClassVar[ReplanCause]

class HealthStatus(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    HEALTH_STATUS_UNSPECIFIED: _ClassVar[HealthStatus]
    HEALTH_STATUS_OK: _ClassVar[HealthStatus]
    HEALTH_STATUS_DEGRADED: _ClassVar[HealthStatus]
    HEALTH_STATUS_FAILING: _ClassVar[HealthStatus]
ROBOT_MODE_UNSPECIFIED: RobotMode
ROBOT_MODE_IDLE: RobotMode
ROBOT_MODE_BUSY: RobotMode
ROBOT_MODE_FREE: RobotMode
ROBOT_MODE_INTERRUPTED: RobotMode
ROBOT_MODE_FAILED: RobotMode
ROBOT_MODE_DECOMMISSIONED: RobotMode
MOTION_STATE_UNSPECIFIED: MotionState
MOTION_STATE_STOPPED: MotionState
MOTION_STATE_WAITING: MotionState
MOTION_STATE_MOVING: MotionState
MOTION_STATE_LIFTING: MotionState
MOTION_STATE_SETTING_DOWN: MotionState
MOTION_STATE_SAFETY_STOP: MotionState
MOTION_STATE_BLOCKED: MotionState
HUMAN_ACTIVITY_UNSPECIFIED: HumanActivity
HUMAN_ACTIVITY_IDLE: HumanActivity
HUMAN_ACTIVITY_WALKING: HumanActivity
HUMAN_ACTIVITY_DWELLING: HumanActivity
HUMAN_ACTIVITY_STOPPED: HumanActivity
HUMAN_ACTIVITY_WAITING: HumanActivity
STEP_ACTION_UNSPECIFIED: StepAction
STEP_ACTION_MOVE: StepAction
STEP_ACTION_LIFT: StepAction
STEP_ACTION_SET_DOWN: StepAction
STEP_ACTION_HOLD: StepAction
ROBOT_COMMAND_KIND_UNSPECIFIED: RobotCommandKind
ROBOT_COMMAND_KIND_STOP: RobotCommandKind
ROBOT_COMMAND_KIND_INTERRUPT: RobotCommandKind
ROBOT_COMMAND_KIND_DECOMMISSION: RobotCommandKind
ROBOT_COMMAND_KIND_RECOMMISSION: RobotCommandKind
INSTRUCTION_KIND_UNSPECIFIED: InstructionKind
INSTRUCTION_KIND_FOLLOW: InstructionKind
INSTRUCTION_KIND_STOP: InstructionKind
INSTRUCTION_KIND_RESUME: InstructionKind
INSTRUCTION_KIND_WAIT: InstructionKind
ORDER_STATUS_CODE_UNSPECIFIED: OrderStatusCode
ORDER_STATUS_CODE_QUEUED: OrderStatusCode
ORDER_STATUS_CODE_ASSIGNED: OrderStatusCode
ORDER_STATUS_CODE_FETCHING: OrderStatusCode
ORDER_STATUS_CODE_DELIVERING: OrderStatusCode
ORDER_STATUS_CODE_AT_STATION: OrderStatusCode
ORDER_STATUS_CODE_RETURNING: OrderStatusCode
ORDER_STATUS_CODE_DONE: OrderStatusCode
ORDER_STATUS_CODE_FAILED: OrderStatusCode
ORDER_STATUS_CODE_CANCELLED: OrderStatusCode
ASSIGNMENT_KIND_UNSPECIFIED: AssignmentKind
ASSIGNMENT_KIND_PICK: AssignmentKind
ASSIGNMENT_KIND_MAINTENANCE: AssignmentKind
REPLAN_CAUSE_UNSPECIFIED: ReplanCause
REPLAN_CAUSE_NEW_JOB: ReplanCause
REPLAN_CAUSE_DELAY: ReplanCause
REPLAN_CAUSE_HUMAN_PLAN: ReplanCause
REPLAN_CAUSE_HIR: ReplanCause
REPLAN_CAUSE_SAFETY_REGION: ReplanCause
REPLAN_CAUSE_FAILED_RETRY: ReplanCause
REPLAN_CAUSE_EVASION: ReplanCause
REPLAN_CAUSE_RESTART: ReplanCause
HEALTH_STATUS_UNSPECIFIED: HealthStatus
HEALTH_STATUS_OK: HealthStatus
HEALTH_STATUS_DEGRADED: HealthStatus
HEALTH_STATUS_FAILING: HealthStatus

class ClockTick(_message.Message):
    __slots__ = ("tick", "sim_ms", "period_ms", "lockstep", "robot_states", "human_states", "events")
    TICK_FIELD_NUMBER: _ClassVar[int]
    SIM_MS_FIELD_NUMBER: _ClassVar[int]
    PERIOD_MS_FIELD_NUMBER: _ClassVar[int]
    LOCKSTEP_FIELD_NUMBER: _ClassVar[int]
    ROBOT_STATES_FIELD_NUMBER: _ClassVar[int]
    HUMAN_STATES_FIELD_NUMBER: _ClassVar[int]
    EVENTS_FIELD_NUMBER: _ClassVar[int]
    tick: int
    sim_ms: int
    period_ms: int
    lockstep: bool
    robot_states: RobotStates
    human_states: _containers.RepeatedCompositeFieldContainer[HumanStates]
    events: _containers.RepeatedCompositeFieldContainer[Event]
    def __init__(self, tick: _Optional[int] = ..., sim_ms: _Optional[int] = ..., period_ms: _Optional[int] = ..., lockstep: _Optional[bool] = ..., robot_states: _Optional[_Union[RobotStates, _Mapping]] = ..., human_states: _Optional[_Iterable[_Union[HumanStates, _Mapping]]] = ..., events: _Optional[_Iterable[_Union[Event, _Mapping]]] = ...) -> None: ...

class TickAck(_message.Message):
    __slots__ = ("tick", "participant")
    TICK_FIELD_NUMBER: _ClassVar[int]
    PARTICIPANT_FIELD_NUMBER: _ClassVar[int]
    tick: int
    participant: str
    def __init__(self, tick: _Optional[int] = ..., participant: _Optional[str] = ...) -> None: ...

class Pose2D(_message.Message):
    __slots__ = ("x", "y", "theta")
    X_FIELD_NUMBER: _ClassVar[int]
    Y_FIELD_NUMBER: _ClassVar[int]
    THETA_FIELD_NUMBER: _ClassVar[int]
    x: float
    y: float
    theta: float
    def __init__(self, x: _Optional[float] = ..., y: _Optional[float] = ..., theta: _Optional[float] = ...) -> None: ...

class RobotState(_message.Message):
    __slots__ = ("id", "pose", "speed", "mode", "motion", "node", "carried_rack", "plan_id", "plan_step", "delay_ms", "seq", "sim_ms", "heading_to")
    ID_FIELD_NUMBER: _ClassVar[int]
    POSE_FIELD_NUMBER: _ClassVar[int]
    SPEED_FIELD_NUMBER: _ClassVar[int]
    MODE_FIELD_NUMBER: _ClassVar[int]
    MOTION_FIELD_NUMBER: _ClassVar[int]
    NODE_FIELD_NUMBER: _ClassVar[int]
    CARRIED_RACK_FIELD_NUMBER: _ClassVar[int]
    PLAN_ID_FIELD_NUMBER: _ClassVar[int]
    PLAN_STEP_FIELD_NUMBER: _ClassVar[int]
    DELAY_MS_FIELD_NUMBER: _ClassVar[int]
    SEQ_FIELD_NUMBER: _ClassVar[int]
    SIM_MS_FIELD_NUMBER: _ClassVar[int]
    HEADING_TO_FIELD_NUMBER: _ClassVar[int]
    id: str
    pose: Pose2D
    speed: float
    mode: RobotMode
    motion: MotionState
    node: str
    carried_rack: str
    plan_id: str
    plan_step: int
    delay_ms: int
    seq: int
    sim_ms: int
    heading_to: str
    def __init__(self, id: _Optional[str] = ..., pose: _Optional[_Union[Pose2D, _Mapping]] = ..., speed: _Optional[float] = ..., mode: _Optional[_Union[RobotMode, str]] = ..., motion: _Optional[_Union[MotionState, str]] = ..., node: _Optional[str] = ..., carried_rack: _Optional[str] = ..., plan_id: _Optional[str] = ..., plan_step: _Optional[int] = ..., delay_ms: _Optional[int] = ..., seq: _Optional[int] = ..., sim_ms: _Optional[int] = ..., heading_to: _Optional[str] = ...) -> None: ...

class RobotStates(_message.Message):
    __slots__ = ("robots", "seq", "sim_ms")
    ROBOTS_FIELD_NUMBER: _ClassVar[int]
    SEQ_FIELD_NUMBER: _ClassVar[int]
    SIM_MS_FIELD_NUMBER: _ClassVar[int]
    robots: _containers.RepeatedCompositeFieldContainer[RobotState]
    seq: int
    sim_ms: int
    def __init__(self, robots: _Optional[_Iterable[_Union[RobotState, _Mapping]]] = ..., seq: _Optional[int] = ..., sim_ms: _Optional[int] = ...) -> None: ...

class HumanState(_message.Message):
    __slots__ = ("id", "pose", "speed", "activity", "plan_id", "assignment_id", "current_node", "next_node", "seq", "sim_ms")
    ID_FIELD_NUMBER: _ClassVar[int]
    POSE_FIELD_NUMBER: _ClassVar[int]
    SPEED_FIELD_NUMBER: _ClassVar[int]
    ACTIVITY_FIELD_NUMBER: _ClassVar[int]
    PLAN_ID_FIELD_NUMBER: _ClassVar[int]
    ASSIGNMENT_ID_FIELD_NUMBER: _ClassVar[int]
    CURRENT_NODE_FIELD_NUMBER: _ClassVar[int]
    NEXT_NODE_FIELD_NUMBER: _ClassVar[int]
    SEQ_FIELD_NUMBER: _ClassVar[int]
    SIM_MS_FIELD_NUMBER: _ClassVar[int]
    id: str
    pose: Pose2D
    speed: float
    activity: HumanActivity
    plan_id: str
    assignment_id: str
    current_node: str
    next_node: str
    seq: int
    sim_ms: int
    def __init__(self, id: _Optional[str] = ..., pose: _Optional[_Union[Pose2D, _Mapping]] = ..., speed: _Optional[float] = ..., activity: _Optional[_Union[HumanActivity, str]] = ..., plan_id: _Optional[str] = ..., assignment_id: _Optional[str] = ..., current_node: _Optional[str] = ..., next_node: _Optional[str] = ..., seq: _Optional[int] = ..., sim_ms: _Optional[int] = ...) -> None: ...

class HumanStates(_message.Message):
    __slots__ = ("humans", "seq", "sim_ms")
    HUMANS_FIELD_NUMBER: _ClassVar[int]
    SEQ_FIELD_NUMBER: _ClassVar[int]
    SIM_MS_FIELD_NUMBER: _ClassVar[int]
    humans: _containers.RepeatedCompositeFieldContainer[HumanState]
    seq: int
    sim_ms: int
    def __init__(self, humans: _Optional[_Iterable[_Union[HumanState, _Mapping]]] = ..., seq: _Optional[int] = ..., sim_ms: _Optional[int] = ...) -> None: ...

class RackState(_message.Message):
    __slots__ = ("id", "node", "carried_by")
    ID_FIELD_NUMBER: _ClassVar[int]
    NODE_FIELD_NUMBER: _ClassVar[int]
    CARRIED_BY_FIELD_NUMBER: _ClassVar[int]
    id: str
    node: str
    carried_by: str
    def __init__(self, id: _Optional[str] = ..., node: _Optional[str] = ..., carried_by: _Optional[str] = ...) -> None: ...

class WorldCounters(_message.Message):
    __slots__ = ("robot_deliveries", "human_deliveries", "encounters", "collisions", "rack_violations", "safety_stops", "plans_rejected", "bus_rejects")
    ROBOT_DELIVERIES_FIELD_NUMBER: _ClassVar[int]
    HUMAN_DELIVERIES_FIELD_NUMBER: _ClassVar[int]
    ENCOUNTERS_FIELD_NUMBER: _ClassVar[int]
    COLLISIONS_FIELD_NUMBER: _ClassVar[int]
    RACK_VIOLATIONS_FIELD_NUMBER: _ClassVar[int]
    SAFETY_STOPS_FIELD_NUMBER: _ClassVar[int]
    PLANS_REJECTED_FIELD_NUMBER: _ClassVar[int]
    BUS_REJECTS_FIELD_NUMBER: _ClassVar[int]
    robot_deliveries: int
    human_deliveries: int
    encounters: int
    collisions: int
    rack_violations: int
    safety_stops: int
    plans_rejected: int
    bus_rejects: int
    def __init__(self, robot_deliveries: _Optional[int] = ..., human_deliveries: _Optional[int] = ..., encounters: _Optional[int] = ..., collisions: _Optional[int] = ..., rack_violations: _Optional[int] = ..., safety_stops: _Optional[int] = ..., plans_rejected: _Optional[int] = ..., bus_rejects: _Optional[int] = ...) -> None: ...

class WorldSnapshot(_message.Message):
    __slots__ = ("robots", "humans", "racks", "counters", "sim_ms", "tick", "layout_name", "assignments")
    ROBOTS_FIELD_NUMBER: _ClassVar[int]
    HUMANS_FIELD_NUMBER: _ClassVar[int]
    RACKS_FIELD_NUMBER: _ClassVar[int]
    COUNTERS_FIELD_NUMBER: _ClassVar[int]
    SIM_MS_FIELD_NUMBER: _ClassVar[int]
    TICK_FIELD_NUMBER: _ClassVar[int]
    LAYOUT_NAME_FIELD_NUMBER: _ClassVar[int]
    ASSIGNMENTS_FIELD_NUMBER: _ClassVar[int]
    robots: RobotStates
    humans: HumanStates
    racks: _containers.RepeatedCompositeFieldContainer[RackState]
    counters: WorldCounters
    sim_ms: int
    tick: int
    layout_name: str
    assignments: _containers.RepeatedCompositeFieldContainer[HumanAssignment]
    def __init__(self, robots: _Optional[_Union[RobotStates, _Mapping]] = ..., humans: _Optional[_Union[HumanStates, _Mapping]] = ..., racks: _Optional[_Iterable[_Union[RackState, _Mapping]]] = ..., counters: _Optional[_Union[WorldCounters, _Mapping]] = ..., sim_ms: _Optional[int] = ..., tick: _Optional[int] = ..., layout_name: _Optional[str] = ..., assignments: _Optional[_Iterable[_Union[HumanAssignment, _Mapping]]] = ...) -> None: ...

class PlanStep(_message.Message):
    __slots__ = ("resource", "enter_ms", "exit_ms", "action")
    RESOURCE_FIELD_NUMBER: _ClassVar[int]
    ENTER_MS_FIELD_NUMBER: _ClassVar[int]
    EXIT_MS_FIELD_NUMBER: _ClassVar[int]
    ACTION_FIELD_NUMBER: _ClassVar[int]
    resource: str
    enter_ms: int
    exit_ms: int
    action: StepAction
    def __init__(self, resource: _Optional[str] = ..., enter_ms: _Optional[int] = ..., exit_ms: _Optional[int] = ..., action: _Optional[_Union[StepAction, str]] = ...) -> None: ...

class TimedPlan(_message.Message):
    __slots__ = ("plan_id", "robot_id", "steps", "job_id", "created_ms", "seq")
    PLAN_ID_FIELD_NUMBER: _ClassVar[int]
    ROBOT_ID_FIELD_NUMBER: _ClassVar[int]
    STEPS_FIELD_NUMBER: _ClassVar[int]
    JOB_ID_FIELD_NUMBER: _ClassVar[int]
    CREATED_MS_FIELD_NUMBER: _ClassVar[int]
    SEQ_FIELD_NUMBER: _ClassVar[int]
    plan_id: str
    robot_id: str
    steps: _containers.RepeatedCompositeFieldContainer[PlanStep]
    job_id: str
    created_ms: int
    seq: int
    def __init__(self, plan_id: _Optional[str] = ..., robot_id: _Optional[str] = ..., steps: _Optional[_Iterable[_Union[PlanStep, _Mapping]]] = ..., job_id: _Optional[str] = ..., created_ms: _Optional[int] = ..., seq: _Optional[int] = ...) -> None: ...

class RobotCommand(_message.Message):
    __slots__ = ("robot_id", "kind", "reason", "seq", "sim_ms")
    ROBOT_ID_FIELD_NUMBER: _ClassVar[int]
    KIND_FIELD_NUMBER: _ClassVar[int]
    REASON_FIELD_NUMBER: _ClassVar[int]
    SEQ_FIELD_NUMBER: _ClassVar[int]
    SIM_MS_FIELD_NUMBER: _ClassVar[int]
    robot_id: str
    kind: RobotCommandKind
    reason: str
    seq: int
    sim_ms: int
    def __init__(self, robot_id: _Optional[str] = ..., kind: _Optional[_Union[RobotCommandKind, str]] = ..., reason: _Optional[str] = ..., seq: _Optional[int] = ..., sim_ms: _Optional[int] = ...) -> None: ...

class HumanPlan(_message.Message):
    __slots__ = ("plan_id", "human_id", "nodes", "windows", "assignment_id", "dwell_s", "created_ms")
    PLAN_ID_FIELD_NUMBER: _ClassVar[int]
    HUMAN_ID_FIELD_NUMBER: _ClassVar[int]
    NODES_FIELD_NUMBER: _ClassVar[int]
    WINDOWS_FIELD_NUMBER: _ClassVar[int]
    ASSIGNMENT_ID_FIELD_NUMBER: _ClassVar[int]
    DWELL_S_FIELD_NUMBER: _ClassVar[int]
    CREATED_MS_FIELD_NUMBER: _ClassVar[int]
    plan_id: str
    human_id: str
    nodes: _containers.RepeatedScalarFieldContainer[str]
    windows: _containers.RepeatedCompositeFieldContainer[PlanStep]
    assignment_id: str
    dwell_s: float
    created_ms: int
    def __init__(self, plan_id: _Optional[str] = ..., human_id: _Optional[str] = ..., nodes: _Optional[_Iterable[str]] = ..., windows: _Optional[_Iterable[_Union[PlanStep, _Mapping]]] = ..., assignment_id: _Optional[str] = ..., dwell_s: _Optional[float] = ..., created_ms: _Optional[int] = ...) -> None: ...

class HumanInstruction(_message.Message):
    __slots__ = ("human_id", "kind", "plan", "reason", "deviated", "seq", "sim_ms")
    HUMAN_ID_FIELD_NUMBER: _ClassVar[int]
    KIND_FIELD_NUMBER: _ClassVar[int]
    PLAN_FIELD_NUMBER: _ClassVar[int]
    REASON_FIELD_NUMBER: _ClassVar[int]
    DEVIATED_FIELD_NUMBER: _ClassVar[int]
    SEQ_FIELD_NUMBER: _ClassVar[int]
    SIM_MS_FIELD_NUMBER: _ClassVar[int]
    human_id: str
    kind: InstructionKind
    plan: HumanPlan
    reason: str
    deviated: bool
    seq: int
    sim_ms: int
    def __init__(self, human_id: _Optional[str] = ..., kind: _Optional[_Union[InstructionKind, str]] = ..., plan: _Optional[_Union[HumanPlan, _Mapping]] = ..., reason: _Optional[str] = ..., deviated: _Optional[bool] = ..., seq: _Optional[int] = ..., sim_ms: _Optional[int] = ...) -> None: ...

class GoalEstimate(_message.Message):
    __slots__ = ("goal", "probability")
    GOAL_FIELD_NUMBER: _ClassVar[int]
    PROBABILITY_FIELD_NUMBER: _ClassVar[int]
    goal: str
    probability: float
    def __init__(self, goal: _Optional[str] = ..., probability: _Optional[float] = ...) -> None: ...

class PredictedPath(_message.Message):
    __slots__ = ("goal", "nodes", "probability")
    GOAL_FIELD_NUMBER: _ClassVar[int]
    NODES_FIELD_NUMBER: _ClassVar[int]
    PROBABILITY_FIELD_NUMBER: _ClassVar[int]
    goal: str
    nodes: _containers.RepeatedScalarFieldContainer[str]
    probability: float
    def __init__(self, goal: _Optional[str] = ..., nodes: _Optional[_Iterable[str]] = ..., probability: _Optional[float] = ...) -> None: ...

class HirReport(_message.Message):
    __slots__ = ("human_id", "deviating", "goals", "paths", "original_goal_likely", "mode", "seq", "sim_ms")
    HUMAN_ID_FIELD_NUMBER: _ClassVar[int]
    DEVIATING_FIELD_NUMBER: _ClassVar[int]
    GOALS_FIELD_NUMBER: _ClassVar[int]
    PATHS_FIELD_NUMBER: _ClassVar[int]
    ORIGINAL_GOAL_LIKELY_FIELD_NUMBER: _ClassVar[int]
    MODE_FIELD_NUMBER: _ClassVar[int]
    SEQ_FIELD_NUMBER: _ClassVar[int]
    SIM_MS_FIELD_NUMBER: _ClassVar[int]
    human_id: str
    deviating: bool
    goals: _containers.RepeatedCompositeFieldContainer[GoalEstimate]
    paths: _containers.RepeatedCompositeFieldContainer[PredictedPath]
    original_goal_likely: bool
    mode: str
    seq: int
    sim_ms: int
    def __init__(self, human_id: _Optional[str] = ..., deviating: _Optional[bool] = ..., goals: _Optional[_Iterable[_Union[GoalEstimate, _Mapping]]] = ..., paths: _Optional[_Iterable[_Union[PredictedPath, _Mapping]]] = ..., original_goal_likely: _Optional[bool] = ..., mode: _Optional[str] = ..., seq: _Optional[int] = ..., sim_ms: _Optional[int] = ...) -> None: ...

class Order(_message.Message):
    __slots__ = ("id", "rack", "sku", "quantity", "station", "priority", "created_ms")
    ID_FIELD_NUMBER: _ClassVar[int]
    RACK_FIELD_NUMBER: _ClassVar[int]
    SKU_FIELD_NUMBER: _ClassVar[int]
    QUANTITY_FIELD_NUMBER: _ClassVar[int]
    STATION_FIELD_NUMBER: _ClassVar[int]
    PRIORITY_FIELD_NUMBER: _ClassVar[int]
    CREATED_MS_FIELD_NUMBER: _ClassVar[int]
    id: str
    rack: str
    sku: str
    quantity: int
    station: str
    priority: int
    created_ms: int
    def __init__(self, id: _Optional[str] = ..., rack: _Optional[str] = ..., sku: _Optional[str] = ..., quantity: _Optional[int] = ..., station: _Optional[str] = ..., priority: _Optional[int] = ..., created_ms: _Optional[int] = ...) -> None: ...

class OrderStatus(_message.Message):
    __slots__ = ("order_id", "status", "robot_id", "rack", "station", "reason", "seq", "sim_ms")
    ORDER_ID_FIELD_NUMBER: _ClassVar[int]
    STATUS_FIELD_NUMBER: _ClassVar[int]
    ROBOT_ID_FIELD_NUMBER: _ClassVar[int]
    RACK_FIELD_NUMBER: _ClassVar[int]
    STATION_FIELD_NUMBER: _ClassVar[int]
    REASON_FIELD_NUMBER: _ClassVar[int]
    SEQ_FIELD_NUMBER: _ClassVar[int]
    SIM_MS_FIELD_NUMBER: _ClassVar[int]
    order_id: str
    status: OrderStatusCode
    robot_id: str
    rack: str
    station: str
    reason: str
    seq: int
    sim_ms: int
    def __init__(self, order_id: _Optional[str] = ..., status: _Optional[_Union[OrderStatusCode, str]] = ..., robot_id: _Optional[str] = ..., rack: _Optional[str] = ..., station: _Optional[str] = ..., reason: _Optional[str] = ..., seq: _Optional[int] = ..., sim_ms: _Optional[int] = ...) -> None: ...

class OrderList(_message.Message):
    __slots__ = ("orders",)
    ORDERS_FIELD_NUMBER: _ClassVar[int]
    orders: _containers.RepeatedCompositeFieldContainer[Order]
    def __init__(self, orders: _Optional[_Iterable[_Union[Order, _Mapping]]] = ...) -> None: ...

class OrderStatusList(_message.Message):
    __slots__ = ("statuses",)
    STATUSES_FIELD_NUMBER: _ClassVar[int]
    statuses: _containers.RepeatedCompositeFieldContainer[OrderStatus]
    def __init__(self, statuses: _Optional[_Iterable[_Union[OrderStatus, _Mapping]]] = ...) -> None: ...

class OrderCancel(_message.Message):
    __slots__ = ("order_id", "reason")
    ORDER_ID_FIELD_NUMBER: _ClassVar[int]
    REASON_FIELD_NUMBER: _ClassVar[int]
    order_id: str
    reason: str
    def __init__(self, order_id: _Optional[str] = ..., reason: _Optional[str] = ...) -> None: ...

class HumanAssignment(_message.Message):
    __slots__ = ("id", "human_id", "kind", "target", "dwell_s", "created_ms")
    ID_FIELD_NUMBER: _ClassVar[int]
    HUMAN_ID_FIELD_NUMBER: _ClassVar[int]
    KIND_FIELD_NUMBER: _ClassVar[int]
    TARGET_FIELD_NUMBER: _ClassVar[int]
    DWELL_S_FIELD_NUMBER: _ClassVar[int]
    CREATED_MS_FIELD_NUMBER: _ClassVar[int]
    id: str
    human_id: str
    kind: AssignmentKind
    target: str
    dwell_s: float
    created_ms: int
    def __init__(self, id: _Optional[str] = ..., human_id: _Optional[str] = ..., kind: _Optional[_Union[AssignmentKind, str]] = ..., target: _Optional[str] = ..., dwell_s: _Optional[float] = ..., created_ms: _Optional[int] = ...) -> None: ...

class FleetRequest(_message.Message):
    __slots__ = ("request_id", "sim_ms", "interrupt", "human_windows", "replan", "evade", "clear_human")
    REQUEST_ID_FIELD_NUMBER: _ClassVar[int]
    SIM_MS_FIELD_NUMBER: _ClassVar[int]
    INTERRUPT_FIELD_NUMBER: _ClassVar[int]
    HUMAN_WINDOWS_FIELD_NUMBER: _ClassVar[int]
    REPLAN_FIELD_NUMBER: _ClassVar[int]
    EVADE_FIELD_NUMBER: _ClassVar[int]
    CLEAR_HUMAN_FIELD_NUMBER: _ClassVar[int]
    request_id: str
    sim_ms: int
    interrupt: InterruptRobots
    human_windows: HumanWindows
    replan: ReplanRobots
    evade: EvadeHuman
    clear_human: ClearHuman
    def __init__(self, request_id: _Optional[str] = ..., sim_ms: _Optional[int] = ..., interrupt: _Optional[_Union[InterruptRobots, _Mapping]] = ..., human_windows: _Optional[_Union[HumanWindows, _Mapping]] = ..., replan: _Optional[_Union[ReplanRobots, _Mapping]] = ..., evade: _Optional[_Union[EvadeHuman, _Mapping]] = ..., clear_human: _Optional[_Union[ClearHuman, _Mapping]] = ...) -> None: ...

class InterruptRobots(_message.Message):
    __slots__ = ("robot_ids", "all", "reason")
    ROBOT_IDS_FIELD_NUMBER: _ClassVar[int]
    ALL_FIELD_NUMBER: _ClassVar[int]
    REASON_FIELD_NUMBER: _ClassVar[int]
    robot_ids: _containers.RepeatedScalarFieldContainer[str]
    all: bool
    reason: str
    def __init__(self, robot_ids: _Optional[_Iterable[str]] = ..., all: _Optional[bool] = ..., reason: _Optional[str] = ...) -> None: ...

class HumanWindows(_message.Message):
    __slots__ = ("human_id", "windows")
    HUMAN_ID_FIELD_NUMBER: _ClassVar[int]
    WINDOWS_FIELD_NUMBER: _ClassVar[int]
    human_id: str
    windows: _containers.RepeatedCompositeFieldContainer[PlanStep]
    def __init__(self, human_id: _Optional[str] = ..., windows: _Optional[_Iterable[_Union[PlanStep, _Mapping]]] = ...) -> None: ...

class ReplanRobots(_message.Message):
    __slots__ = ("robot_ids", "all_held", "cause")
    ROBOT_IDS_FIELD_NUMBER: _ClassVar[int]
    ALL_HELD_FIELD_NUMBER: _ClassVar[int]
    CAUSE_FIELD_NUMBER: _ClassVar[int]
    robot_ids: _containers.RepeatedScalarFieldContainer[str]
    all_held: bool
    cause: ReplanCause
    def __init__(self, robot_ids: _Optional[_Iterable[str]] = ..., all_held: _Optional[bool] = ..., cause: _Optional[_Union[ReplanCause, str]] = ...) -> None: ...

class EvadeHuman(_message.Message):
    __slots__ = ("human_id", "windows", "robot_ids", "first_failure_only")
    HUMAN_ID_FIELD_NUMBER: _ClassVar[int]
    WINDOWS_FIELD_NUMBER: _ClassVar[int]
    ROBOT_IDS_FIELD_NUMBER: _ClassVar[int]
    FIRST_FAILURE_ONLY_FIELD_NUMBER: _ClassVar[int]
    human_id: str
    windows: _containers.RepeatedCompositeFieldContainer[PlanStep]
    robot_ids: _containers.RepeatedScalarFieldContainer[str]
    first_failure_only: bool
    def __init__(self, human_id: _Optional[str] = ..., windows: _Optional[_Iterable[_Union[PlanStep, _Mapping]]] = ..., robot_ids: _Optional[_Iterable[str]] = ..., first_failure_only: _Optional[bool] = ...) -> None: ...

class ClearHuman(_message.Message):
    __slots__ = ("human_id",)
    HUMAN_ID_FIELD_NUMBER: _ClassVar[int]
    human_id: str
    def __init__(self, human_id: _Optional[str] = ...) -> None: ...

class FleetReply(_message.Message):
    __slots__ = ("request_id", "ok", "error", "robot_ids", "failed", "sim_ms")
    REQUEST_ID_FIELD_NUMBER: _ClassVar[int]
    OK_FIELD_NUMBER: _ClassVar[int]
    ERROR_FIELD_NUMBER: _ClassVar[int]
    ROBOT_IDS_FIELD_NUMBER: _ClassVar[int]
    FAILED_FIELD_NUMBER: _ClassVar[int]
    SIM_MS_FIELD_NUMBER: _ClassVar[int]
    request_id: str
    ok: bool
    error: str
    robot_ids: _containers.RepeatedScalarFieldContainer[str]
    failed: _containers.RepeatedScalarFieldContainer[str]
    sim_ms: int
    def __init__(self, request_id: _Optional[str] = ..., ok: _Optional[bool] = ..., error: _Optional[str] = ..., robot_ids: _Optional[_Iterable[str]] = ..., failed: _Optional[_Iterable[str]] = ..., sim_ms: _Optional[int] = ...) -> None: ...

class RackDelivered(_message.Message):
    __slots__ = ("robot_id", "rack", "station", "order_id")
    ROBOT_ID_FIELD_NUMBER: _ClassVar[int]
    RACK_FIELD_NUMBER: _ClassVar[int]
    STATION_FIELD_NUMBER: _ClassVar[int]
    ORDER_ID_FIELD_NUMBER: _ClassVar[int]
    robot_id: str
    rack: str
    station: str
    order_id: str
    def __init__(self, robot_id: _Optional[str] = ..., rack: _Optional[str] = ..., station: _Optional[str] = ..., order_id: _Optional[str] = ...) -> None: ...

class HumanTaskDone(_message.Message):
    __slots__ = ("human_id", "assignment_id", "node")
    HUMAN_ID_FIELD_NUMBER: _ClassVar[int]
    ASSIGNMENT_ID_FIELD_NUMBER: _ClassVar[int]
    NODE_FIELD_NUMBER: _ClassVar[int]
    human_id: str
    assignment_id: str
    node: str
    def __init__(self, human_id: _Optional[str] = ..., assignment_id: _Optional[str] = ..., node: _Optional[str] = ...) -> None: ...

class Encounter(_message.Message):
    __slots__ = ("robot_id", "human_id", "distance")
    ROBOT_ID_FIELD_NUMBER: _ClassVar[int]
    HUMAN_ID_FIELD_NUMBER: _ClassVar[int]
    DISTANCE_FIELD_NUMBER: _ClassVar[int]
    robot_id: str
    human_id: str
    distance: float
    def __init__(self, robot_id: _Optional[str] = ..., human_id: _Optional[str] = ..., distance: _Optional[float] = ...) -> None: ...

class Collision(_message.Message):
    __slots__ = ("robot_a", "robot_b", "resource_a", "resource_b")
    ROBOT_A_FIELD_NUMBER: _ClassVar[int]
    ROBOT_B_FIELD_NUMBER: _ClassVar[int]
    RESOURCE_A_FIELD_NUMBER: _ClassVar[int]
    RESOURCE_B_FIELD_NUMBER: _ClassVar[int]
    robot_a: str
    robot_b: str
    resource_a: str
    resource_b: str
    def __init__(self, robot_a: _Optional[str] = ..., robot_b: _Optional[str] = ..., resource_a: _Optional[str] = ..., resource_b: _Optional[str] = ...) -> None: ...

class RackViolation(_message.Message):
    __slots__ = ("robot_id", "rack", "node")
    ROBOT_ID_FIELD_NUMBER: _ClassVar[int]
    RACK_FIELD_NUMBER: _ClassVar[int]
    NODE_FIELD_NUMBER: _ClassVar[int]
    robot_id: str
    rack: str
    node: str
    def __init__(self, robot_id: _Optional[str] = ..., rack: _Optional[str] = ..., node: _Optional[str] = ...) -> None: ...

class SafetyStop(_message.Message):
    __slots__ = ("robot_id", "human_id", "released")
    ROBOT_ID_FIELD_NUMBER: _ClassVar[int]
    HUMAN_ID_FIELD_NUMBER: _ClassVar[int]
    RELEASED_FIELD_NUMBER: _ClassVar[int]
    robot_id: str
    human_id: str
    released: bool
    def __init__(self, robot_id: _Optional[str] = ..., human_id: _Optional[str] = ..., released: _Optional[bool] = ...) -> None: ...

class Replan(_message.Message):
    __slots__ = ("robot_id", "cause", "detail", "latency_us")
    ROBOT_ID_FIELD_NUMBER: _ClassVar[int]
    CAUSE_FIELD_NUMBER: _ClassVar[int]
    DETAIL_FIELD_NUMBER: _ClassVar[int]
    LATENCY_US_FIELD_NUMBER: _ClassVar[int]
    robot_id: str
    cause: ReplanCause
    detail: str
    latency_us: int
    def __init__(self, robot_id: _Optional[str] = ..., cause: _Optional[_Union[ReplanCause, str]] = ..., detail: _Optional[str] = ..., latency_us: _Optional[int] = ...) -> None: ...

class PlanRejected(_message.Message):
    __slots__ = ("plan_id", "robot_id", "reason")
    PLAN_ID_FIELD_NUMBER: _ClassVar[int]
    ROBOT_ID_FIELD_NUMBER: _ClassVar[int]
    REASON_FIELD_NUMBER: _ClassVar[int]
    plan_id: str
    robot_id: str
    reason: str
    def __init__(self, plan_id: _Optional[str] = ..., robot_id: _Optional[str] = ..., reason: _Optional[str] = ...) -> None: ...

class Event(_message.Message):
    __slots__ = ("seq", "sim_ms", "rack_delivered", "human_task_done", "encounter", "collision", "rack_violation", "safety_stop", "replan", "plan_rejected", "robot_delay", "human_replan", "alert")
    SEQ_FIELD_NUMBER: _ClassVar[int]
    SIM_MS_FIELD_NUMBER: _ClassVar[int]
    RACK_DELIVERED_FIELD_NUMBER: _ClassVar[int]
    HUMAN_TASK_DONE_FIELD_NUMBER: _ClassVar[int]
    ENCOUNTER_FIELD_NUMBER: _ClassVar[int]
    COLLISION_FIELD_NUMBER: _ClassVar[int]
    RACK_VIOLATION_FIELD_NUMBER: _ClassVar[int]
    SAFETY_STOP_FIELD_NUMBER: _ClassVar[int]
    REPLAN_FIELD_NUMBER: _ClassVar[int]
    PLAN_REJECTED_FIELD_NUMBER: _ClassVar[int]
    ROBOT_DELAY_FIELD_NUMBER: _ClassVar[int]
    HUMAN_REPLAN_FIELD_NUMBER: _ClassVar[int]
    ALERT_FIELD_NUMBER: _ClassVar[int]
    seq: int
    sim_ms: int
    rack_delivered: RackDelivered
    human_task_done: HumanTaskDone
    encounter: Encounter
    collision: Collision
    rack_violation: RackViolation
    safety_stop: SafetyStop
    replan: Replan
    plan_rejected: PlanRejected
    robot_delay: RobotDelay
    human_replan: HumanReplan
    alert: ServiceAlert
    def __init__(self, seq: _Optional[int] = ..., sim_ms: _Optional[int] = ..., rack_delivered: _Optional[_Union[RackDelivered, _Mapping]] = ..., human_task_done: _Optional[_Union[HumanTaskDone, _Mapping]] = ..., encounter: _Optional[_Union[Encounter, _Mapping]] = ..., collision: _Optional[_Union[Collision, _Mapping]] = ..., rack_violation: _Optional[_Union[RackViolation, _Mapping]] = ..., safety_stop: _Optional[_Union[SafetyStop, _Mapping]] = ..., replan: _Optional[_Union[Replan, _Mapping]] = ..., plan_rejected: _Optional[_Union[PlanRejected, _Mapping]] = ..., robot_delay: _Optional[_Union[RobotDelay, _Mapping]] = ..., human_replan: _Optional[_Union[HumanReplan, _Mapping]] = ..., alert: _Optional[_Union[ServiceAlert, _Mapping]] = ...) -> None: ...

class ServiceAlert(_message.Message):
    __slots__ = ("service", "dependency", "message", "cleared")
    SERVICE_FIELD_NUMBER: _ClassVar[int]
    DEPENDENCY_FIELD_NUMBER: _ClassVar[int]
    MESSAGE_FIELD_NUMBER: _ClassVar[int]
    CLEARED_FIELD_NUMBER: _ClassVar[int]
    service: str
    dependency: str
    message: str
    cleared: bool
    def __init__(self, service: _Optional[str] = ..., dependency: _Optional[str] = ..., message: _Optional[str] = ..., cleared: _Optional[bool] = ...) -> None: ...

class HumanReplan(_message.Message):
    __slots__ = ("human_id", "cause", "instruction", "plan_id", "detail", "mode")
    HUMAN_ID_FIELD_NUMBER: _ClassVar[int]
    CAUSE_FIELD_NUMBER: _ClassVar[int]
    INSTRUCTION_FIELD_NUMBER: _ClassVar[int]
    PLAN_ID_FIELD_NUMBER: _ClassVar[int]
    DETAIL_FIELD_NUMBER: _ClassVar[int]
    MODE_FIELD_NUMBER: _ClassVar[int]
    human_id: str
    cause: ReplanCause
    instruction: InstructionKind
    plan_id: str
    detail: str
    mode: str
    def __init__(self, human_id: _Optional[str] = ..., cause: _Optional[_Union[ReplanCause, str]] = ..., instruction: _Optional[_Union[InstructionKind, str]] = ..., plan_id: _Optional[str] = ..., detail: _Optional[str] = ..., mode: _Optional[str] = ...) -> None: ...

class RobotDelay(_message.Message):
    __slots__ = ("robot_id", "plan_id", "delay_ms", "reason")
    ROBOT_ID_FIELD_NUMBER: _ClassVar[int]
    PLAN_ID_FIELD_NUMBER: _ClassVar[int]
    DELAY_MS_FIELD_NUMBER: _ClassVar[int]
    REASON_FIELD_NUMBER: _ClassVar[int]
    robot_id: str
    plan_id: str
    delay_ms: int
    reason: str
    def __init__(self, robot_id: _Optional[str] = ..., plan_id: _Optional[str] = ..., delay_ms: _Optional[int] = ..., reason: _Optional[str] = ...) -> None: ...

class ServiceHealth(_message.Message):
    __slots__ = ("service", "instance", "status", "detail", "counters", "uptime_ms", "seq")
    class CountersEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: int
        def __init__(self, key: _Optional[str] = ..., value: _Optional[int] = ...) -> None: ...
    SERVICE_FIELD_NUMBER: _ClassVar[int]
    INSTANCE_FIELD_NUMBER: _ClassVar[int]
    STATUS_FIELD_NUMBER: _ClassVar[int]
    DETAIL_FIELD_NUMBER: _ClassVar[int]
    COUNTERS_FIELD_NUMBER: _ClassVar[int]
    UPTIME_MS_FIELD_NUMBER: _ClassVar[int]
    SEQ_FIELD_NUMBER: _ClassVar[int]
    service: str
    instance: str
    status: HealthStatus
    detail: str
    counters: _containers.ScalarMap[str, int]
    uptime_ms: int
    seq: int
    def __init__(self, service: _Optional[str] = ..., instance: _Optional[str] = ..., status: _Optional[_Union[HealthStatus, str]] = ..., detail: _Optional[str] = ..., counters: _Optional[_Mapping[str, int]] = ..., uptime_ms: _Optional[int] = ..., seq: _Optional[int] = ...) -> None: ...
