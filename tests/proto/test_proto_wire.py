"""The wire format: generated code up to date, codec round trips and refusals, key space."""

from __future__ import annotations

import importlib

import pytest

from skillcell.proto import codec, generate
from skillcell.proto import skillcell_pb2 as pb
from skillcell.proto.keys import InvalidNameError, Keys


def test_generated_code_matches_the_schema(tmp_path):
    written = generate.generate(tmp_path)
    assert written, "protoc wrote nothing"
    for path in written:
        committed = generate.PROTO_DIR / path.name
        assert committed.read_bytes() == path.read_bytes(), (
            f"{committed.name} is stale: run `python -m skillcell.proto.generate`"
        )


def test_generated_code_imports_with_the_installed_runtime():
    module = importlib.reload(pb)
    assert module.DESCRIPTOR.package == "skillcell.v1"
    names = set(module.DESCRIPTOR.message_types_by_name)
    required = {
        "TrackerSample",
        "RecordRequest",
        "RecordReply",
        "DemoList",
        "Demo",
        "SkillList",
        "Skill",
        "LearnRequest",
        "LearnReport",
        "ExecuteRequest",
        "ExecuteReply",
        "StopRequest",
        "StopReply",
        "JointSetpoint",
        "JointState",
        "Event",
        "ServiceStatus",
        "ErrorReply",
    }
    assert required <= names


@pytest.mark.parametrize("fmt", list(codec.WireFormat))
def test_codec_round_trip(fmt):
    message = pb.JointSetpoint(sequence=7, time=1.25, joint_names=["a", "b"], q=[0.1, -0.2])
    payload, encoding = codec.encode(message, fmt)
    assert codec.decode(payload, encoding, pb.JointSetpoint) == message
    if fmt is codec.WireFormat.PROTOBUF:
        assert encoding == "application/protobuf;skillcell.v1.JointSetpoint"
    else:
        assert encoding == "application/json"


def test_codec_reads_untyped_bytes_as_protobuf_and_empty_as_default():
    message = pb.TrackerSample(time=2.0)
    assert codec.decode(message.SerializeToString(), "zenoh/bytes", pb.TrackerSample) == message
    assert codec.decode(b"", codec.JSON, pb.TrackerSample) == pb.TrackerSample()


@pytest.mark.parametrize(
    ("payload", "encoding", "match"),
    [
        (b"\xff\xff\xff", "application/protobuf", "not a valid protobuf"),
        (b"{nope", "application/json", "not a valid JSON"),
        (b'{"time": "soon"}', "application/json", "not a valid JSON"),
        (b'{"colour": 1}', "application/json", "not a valid JSON"),
        (b"", "application/protobuf;skillcell.v1.Event", "expected a skillcell.v1.TrackerSample"),
        (b"hello", "text/plain", "unsupported encoding"),
    ],
)
def test_codec_refuses_clearly(payload, encoding, match):
    with pytest.raises(codec.CodecError, match=match):
        codec.decode(payload, encoding, pb.TrackerSample)


def test_keys_are_built_from_the_prefix():
    keys = Keys.for_cell("cellA")
    assert keys.prefix == "skillcell/cellA"
    assert keys.tracker_pose("pen") == "skillcell/cellA/tracker/pen/pose"
    assert keys.tracker_status("optitrack") == "skillcell/cellA/tracker/optitrack/status"
    assert keys.tool_of_tracker_key(keys.tracker_status("optitrack")) is None  # not a pose
    assert keys.learn("paint") == "skillcell/cellA/skills/paint/learn"
    assert keys.execute("paint") == "skillcell/cellA/skills/paint/execute"
    assert keys.robot_setpoint == "skillcell/cellA/robot/setpoint"
    assert keys.robot_pause == "skillcell/cellA/robot/pause"
    assert keys.robot_resume == "skillcell/cellA/robot/resume"
    assert keys.robot_move == "skillcell/cellA/robot/move"
    assert keys.calibration == "skillcell/cellA/calibration"
    assert keys.calibration_solve == "skillcell/cellA/calibration/solve"
    assert keys.alive_service == "skillcell/cellA/alive/service"
    assert keys.tool_of_tracker_key("skillcell/cellA/tracker/pen/pose") == "pen"
    assert keys.skill_of_key("skillcell/cellA/skills/paint/learn", "learn") == "paint"
    assert keys.skill_of_demos_key("skillcell/cellA/demos/record") is None
    assert keys.skill_of_demos_key("skillcell/cellA/demos/paint") == "paint"


@pytest.mark.parametrize("name", ["", "a/b", "*", "**", "a*", "-x", "record", "x" * 65, "a b"])
def test_names_that_are_not_one_plain_chunk_are_refused(name):
    with pytest.raises(InvalidNameError):
        Keys().skill(name)
