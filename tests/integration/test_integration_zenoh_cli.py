"""docs/service.md's requests made with an independent client: ``zenoh-cli`` (PyPI).

A real ``skillcell serve`` on 127.0.0.1 (multicast scouting off) and the ``zenoh`` command of
zenoh-cli as a Zenoh client of it (``--mode client --connect ... --cfg
scouting/multicast/enabled:false``). zenoh-cli sends payloads without an encoding and prints
an error reply's payload as the repr of its bytes on stderr: JSON payloads are read as JSON when
the selector says ``encoding=json``, and errors to requests that name no encoding are JSON.
"""

from __future__ import annotations

import ast
import base64
import io
import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from harness.processes import (
    ProcessGroup,
    ServiceProcess,
    open_client_session,
    write_service_config,
)
from skillcell.learning.skill import FeatureSetScore, GeneralizedTrajectory, LearnReport, Skill
from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.client.session import ServiceClient
from skillcell.service.node.config import load
from skillcell.service.node.zenoh_config import free_port
from skillcell.service.storage.store import Store

pytestmark = pytest.mark.integration

ZENOH = shutil.which("zenoh", path=str(Path(__file__).resolve().parents[2] / ".venv" / "bin"))
ZENOH = ZENOH or shutil.which("zenoh")
PREFIX = "skillcell/cell1"


@pytest.fixture(scope="module")
def service(tmp_path_factory):
    if ZENOH is None:
        pytest.fail("zenoh-cli's `zenoh` command is missing: pip install -e '.[test]'")
    tmp = tmp_path_factory.mktemp("zenoh_cli")
    data = tmp / "data"
    data.mkdir()
    store = Store(data / "skillcell.sqlite")
    times = np.linspace(0.0, 1.0, 21)
    trajectory = GeneralizedTrajectory.from_path(times, np.column_stack([times, times, times]))
    report = LearnReport("pos", 1, 2, 1, FeatureSetScore((1.0,)), None, 0, ((0.0,),))
    store.store_skill("paint", Skill(trajectory, report), demo_ids=[], task="painting")
    store.close()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = write_service_config(tmp / "cell.toml", data, endpoint, "[learner]\nwarm_up = false\n")
    group = ProcessGroup()
    process = ServiceProcess(group, config, tmp / "service.log", endpoint)
    try:
        process.start()
        with open_client_session(endpoint) as session:
            process.wait_ready(ServiceClient(session, load(config).keys, timeout_s=5.0))
        yield endpoint
    finally:
        group.close()


def zenoh_cli(endpoint: str, *args: str) -> subprocess.CompletedProcess:
    argv = [
        ZENOH, "--mode", "client", "--connect", endpoint,
        "--cfg", "scouting/multicast/enabled:false", *args,
    ]  # fmt: skip
    return subprocess.run(argv, capture_output=True, text=True, timeout=60)


def error_reply(result: subprocess.CompletedProcess) -> dict:
    """The error payload zenoh-cli logged (``Received error (b'...')``), as JSON."""
    match = re.search(r"Received error \((b'.*'|b\".*\")\) on get", result.stderr)
    assert match, f"no error reply in: {result.stderr!r}"
    return json.loads(ast.literal_eval(match.group(1)))


def test_reads_answer_json_as_the_selector_asks(service):
    result = zenoh_cli(service, "get", "-s", f"{PREFIX}/skills?encoding=json", "--decoder", "json")
    assert result.returncode == 0, result.stderr
    (line,) = result.stdout.splitlines()
    skills = json.loads(line)["skills"]
    assert [(s["name"], s["version"]) for s in skills] == [("paint", 1)]
    result = zenoh_cli(service, "get", "-s", f"{PREFIX}/status?encoding=json", "--decoder", "json")
    assert json.loads(result.stdout)["prefix"] == PREFIX
    result = zenoh_cli(service, "liveliness", "get", "-k", f"{PREFIX}/alive/service", "-t", "5")
    assert f"{PREFIX}/alive/service" in result.stdout + result.stderr


def test_a_json_payload_without_encoding_is_read_as_json(service):
    record = f"{PREFIX}/demos/record?encoding=json"
    start = '{"action": "START", "skill": "paint", "tool": "pen", "note": "from zenoh-cli"}'
    result = zenoh_cli(service, "get", "-s", record, "-v", start, "--encoder", "json",
                       "--decoder", "json")  # fmt: skip
    assert result.returncode == 0 and "Received error" not in result.stderr, result.stderr
    reply = json.loads(result.stdout)
    assert reply["accepted"] and reply["state"] == "RECORDING"
    assert reply["demo"]["note"] == "from zenoh-cli"  # the payload's fields were read
    stop = '{"action": "DISCARD", "tool": "pen"}'
    result = zenoh_cli(service, "get", "-s", record, "-v", stop, "--decoder", "json")
    assert json.loads(result.stdout)["demo"]["state"] == "DISCARDED"
    # The learn request of the issue: parsed (demo_ids read), refused for a reason of its own.
    learn = f"{PREFIX}/skills/paint/learn?encoding=json"
    result = zenoh_cli(service, "get", "-s", learn, "-v", '{"features": "pos,vel"}',
                       "--encoder", "json")  # fmt: skip
    error = error_reply(result)
    assert error["code"] == "FAILED" and "0 complete demo" in error["message"]


def test_errors_to_requests_without_any_encoding_are_readable(service):
    result = zenoh_cli(service, "get", "-s", f"{PREFIX}/skills/nope")
    error = error_reply(result)
    assert error["code"] == "NOT_FOUND" and error["message"] == "unknown skill 'nope'"
    learn = f"{PREFIX}/skills/paint/learn"  # a JSON payload, but nothing says it is JSON
    result = zenoh_cli(service, "get", "-s", learn, "-v", '{"features": "pos,vel"}')
    error = error_reply(result)
    assert error["code"] == "BAD_REQUEST"
    assert "needs the encoding application/json or ?encoding=json" in error["message"]
    # A request that names protobuf still gets its errors in protobuf.
    result = zenoh_cli(service, "get", "-s", f"{PREFIX}/skills/nope?encoding=protobuf")
    match = re.search(r"Received error \((b'.*'|b\".*\")\) on get", result.stderr)
    assert match
    message = pb.ErrorReply.FromString(ast.literal_eval(match.group(1)))
    assert message.code == pb.ErrorReply.NOT_FOUND


def test_an_export_comes_as_the_file_bytes(service):
    result = zenoh_cli(service, "get", "-s", f"{PREFIX}/export?skill=paint", "--decoder", "base64")
    assert result.returncode == 0, result.stderr
    data = base64.b64decode(result.stdout.strip())
    reader = make_reader(io.BytesIO(data))
    topics = [channel.topic for _, channel, _ in reader.iter_messages()]
    assert topics.count("/skills/paint/trajectory") == 21 and topics.count("/skills/paint") == 1
