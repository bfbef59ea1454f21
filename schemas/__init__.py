"""robocell schemas: pydantic v2 models of every message and stored record (see schemas.messages)."""

from robocell.schemas.base import MalformedPayloadError, Message, PayloadTooLargeError, SchemaVersionError
from robocell.schemas.limits import SCHEMA_VERSION
from robocell.schemas.messages import (
    ALL_MESSAGES,
    METHOD_NAMES,
    AnomalyEvent,
    Demonstration,
    DemoSummary,
    ErrorReply,
    JointTrajectory,
    ModelIndex,
    RecoveryPath,
    RecoveryRequest,
    SkillIndex,
    SkillModel,
    SkillSummary,
    StoreAck,
    TrainReply,
    TrainRequest,
    ViaPoint,
)

__all__ = [
    "ALL_MESSAGES",
    "METHOD_NAMES",
    "SCHEMA_VERSION",
    "AnomalyEvent",
    "Demonstration",
    "DemoSummary",
    "ErrorReply",
    "JointTrajectory",
    "MalformedPayloadError",
    "Message",
    "ModelIndex",
    "PayloadTooLargeError",
    "RecoveryPath",
    "RecoveryRequest",
    "SchemaVersionError",
    "SkillIndex",
    "SkillModel",
    "SkillSummary",
    "StoreAck",
    "TrainReply",
    "TrainRequest",
    "ViaPoint",
]
