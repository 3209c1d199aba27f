"""Message schemas, wire codec and key names of the eyehand bus."""

from schemas.codec import SCHEMA_VERSION, decode, decode_any, encode, encode_frame
from schemas.errors import SchemaError
from schemas.messages import (
    MESSAGE_TYPES,
    ControllerStatus,
    Frame,
    Health,
    HeldFrames,
    JointCommand,
    JointState,
    Message,
    RewardPairQuery,
    RewardPairReply,
    RewardVector,
    RobotInfo,
    SceneRef,
    ServoGoal,
    ServoSummary,
    SimReset,
    WorldState,
)

__all__ = [
    "MESSAGE_TYPES",
    "SCHEMA_VERSION",
    "ControllerStatus",
    "Frame",
    "Health",
    "HeldFrames",
    "JointCommand",
    "JointState",
    "Message",
    "RewardPairQuery",
    "RewardPairReply",
    "RewardVector",
    "RobotInfo",
    "SceneRef",
    "SchemaError",
    "ServoGoal",
    "ServoSummary",
    "SimReset",
    "WorldState",
    "decode",
    "decode_any",
    "encode",
    "encode_frame",
]
