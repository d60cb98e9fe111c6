"""Hostile queries against every queryable of a real service (in process, Zenoh on loopback).

The service runs with all its components (recorder, library, learner, executor with its control
process) on a real SQLite store seeded with two skill versions and demos. Hypothesis sends
random payloads (bytes, truncated or foreign protobuf, JSON with wrong types, valid messages with
NaN/inf and odd strings), any encoding, unknown or odd skill names, wildcard keys and selector
parameters that don't parse. Every refusal must be a clear ErrorReply (never INTERNAL), every
concrete query gets exactly one reply, the store is unchanged by every refused query, and the
service keeps answering.
"""

from __future__ import annotations

import re
from collections import Counter
from collections.abc import Iterator

import pytest
import zenoh
from google.protobuf.message import Message
from hypothesis import given
from hypothesis import strategies as st

from harness.answers import Answer
from harness.cases import PROPERTY_SETTINGS, report_cases
from harness.inprocess import InProcessService, loopback_config
from harness.seeding import seed_store
from harness.snapshots import store_snapshot
from harness.strategies import ODD_TEXT, hostile_json, messages
from skillcell.proto import codec
from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.calibration.component import Calibrator
from skillcell.service.executor import Executor
from skillcell.service.ingest.recorder import Recorder
from skillcell.service.learner.component import Learner
from skillcell.service.library.component import Library
from skillcell.service.storage.store import DEMO_STATES

pytestmark = pytest.mark.integration

SKILL = "paint"
STRICT_INT = re.compile(r"[0-9]{1,18}")
FLAG_VALUES = {"", "1", "true", "yes", "on", "0", "false", "no", "off"}


@pytest.fixture(scope="module")
def cell(tmp_path_factory: pytest.TempPathFactory) -> Iterator[InProcessService]:
    data = tmp_path_factory.mktemp("queries") / "data"
    data.mkdir()
    seeded = seed_store(data / "skillcell.sqlite", SKILL)
    config = loopback_config(
        data, recorder={"stop_grace_s": 0.05}, robot={"stale_feedback_ms": 100.0}
    )
    with InProcessService(config, [Recorder, Library, Learner, Calibrator, Executor]) as service:
        service.seeded = seeded  # type: ignore[attr-defined]
        yield service


def endpoints(cell: InProcessService) -> dict[str, tuple[str, type[Message] | None, type[Message]]]:
    """Queryable name → (key, request type, reply type) for the concrete keys."""
    keys = cell.keys
    return {
        "record": (keys.record, pb.RecordRequest, pb.RecordReply),
        "demos": (keys.demos, None, pb.DemoList),
        "demos_of": (keys.demos_of(SKILL), None, pb.DemoList),
        "skills": (keys.skills, None, pb.SkillList),
        "skill": (keys.skill(SKILL), None, pb.Skill),
        "learn": (keys.learn(SKILL), pb.LearnRequest, pb.LearnReport),
        "execute": (keys.execute(SKILL), pb.ExecuteRequest, pb.ExecuteReply),
        "stop": (keys.robot_stop, pb.StopRequest, pb.StopReply),
        "pause": (keys.robot_pause, pb.StopRequest, pb.StopReply),
        "resume": (keys.robot_resume, pb.StopRequest, pb.StopReply),
        "status": (keys.status, None, pb.ServiceStatus),
        "move": (keys.robot_move, pb.MoveRequest, pb.ExecuteReply),
        "calibration": (keys.calibration, None, pb.Calibration),
        "calibration_solve": (keys.calibration_solve, pb.CalibrationRequest, pb.CalibrationReply),
    }


PARAM_NAMES = ["encoding", "version", "trajectory", "all", "delete", "state", "x"]
PARAM_VALUES = st.sampled_from(
    [
        "",
        "1",
        "2",
        "-1",
        "0",
        "1e3",
        "١",
        "٢",
        " 1",
        "1_0",
        "+1",
        "99999999999999999999",
        "2.0",
        "true",
        "TRUE",
        "nope",
        "json",
        "protobuf",
        "xml",
        "application/json",
        "complete",
        "lost",
        "recording",
        "%00",
        "\u202e",
        "NaN",
    ]
) | ODD_TEXT.filter(lambda s: not any(c in s for c in ";=#"))


@st.composite
def parameters(draw: st.DrawFn) -> str:
    """Selector parameters; ``delete`` never names a valid id (that would be a real delete)."""
    names = draw(st.lists(st.sampled_from(PARAM_NAMES), max_size=3))
    hostile_delete = PARAM_VALUES.filter(lambda v: not STRICT_INT.fullmatch(v))
    return ";".join(f"{n}={draw(hostile_delete if n == 'delete' else PARAM_VALUES)}" for n in names)


def valid_chunk(text: str) -> bool:
    try:
        zenoh.KeyExpr(f"a/{text}/b")
    except zenoh.ZError:
        return False
    return "/" not in text and bool(text)


ODD_NAMES = st.sampled_from(["paint", "nope", "record", "a.b", "-x", "ünï", "x" * 65]) | ODD_TEXT


def violations_of_parameters(name: str, params: dict[str, str], encoded: bool) -> list[str]:
    """Parameters of this query that a correct service must refuse (empty: all acceptable).

    ``encoded``: the query payload names its encoding, which then decides the reply's.
    """
    wrong = []
    encoding = params.get("encoding") if not encoded else None
    if encoding and encoding.strip().lower() not in (
        "json",
        "protobuf",
        codec.JSON,
        codec.PROTOBUF,
        "text/json",
        "application/json5",
    ):
        wrong.append("encoding")
    integers = {
        "skill": ("version", "delete"),
        "demos": ("delete",),
        "demos_of": ("delete",),
        "calibration": ("version",),
    }
    flags = {"skills": ("all",), "skill": ("trajectory",)}
    for key in integers.get(name, ()):
        if key in params and params[key] != "" and not STRICT_INT.fullmatch(params[key]):
            wrong.append(key)
    for key in flags.get(name, ()):
        if key in params and params[key].strip().lower() not in FLAG_VALUES:
            wrong.append(key)
    if name in ("demos", "demos_of") and params.get("state") not in (None, "", *DEMO_STATES):
        wrong.append("state")
    return wrong


class Tally:
    def __init__(self) -> None:
        self.outcomes: Counter[str] = Counter()
        self.cases = 0


def check_answers(
    cell: InProcessService, answers: list[Answer], reply_type: type[Message], concrete: bool
) -> list[Answer]:
    if concrete:
        assert len(answers) == 1, f"a concrete query gets exactly one reply, got {answers}"
    for answer in answers:
        if answer.ok:
            continue
        assert answer.error is not None, f"error reply is not an ErrorReply: {answer.error_text!r}"
        assert answer.error.code != pb.ErrorReply.INTERNAL, answer.error.message
        assert answer.error.code != pb.ErrorReply.CODE_UNSPECIFIED, answer.error
        assert answer.error.message, "an error reply must say why"
    return answers


def test_hostile_queries_get_clear_errors_and_leave_the_store_unchanged(
    cell: InProcessService,
):
    table = endpoints(cell)
    tally = Tally()
    baseline = {"digest": store_snapshot(cell.store_path)}
    events_before = cell.events.mark()

    payload_kinds = st.sampled_from(["none", "bytes", "json", "foreign", "message", "truncated"])

    @PROPERTY_SETTINGS
    @given(data=st.data())
    def prop(data: st.DataObject) -> None:
        name = data.draw(st.sampled_from(sorted(table)), label="queryable")
        key, request_type, reply_type = table[name]
        kind = data.draw(payload_kinds, label="payload kind")
        target = request_type or data.draw(st.sampled_from([pb.RecordRequest, pb.Skill]))
        payload: bytes | None = None
        if kind == "bytes":
            payload = data.draw(st.binary(max_size=120))
        elif kind == "json":
            payload = data.draw(hostile_json(target))
        elif kind == "foreign":
            foreign = data.draw(st.sampled_from([pb.JointState, pb.Event, pb.Skill, pb.Demo]))
            payload = data.draw(messages(foreign)).SerializeToString()
        elif kind in ("message", "truncated"):
            wire = data.draw(messages(target)).SerializeToString()
            payload = wire[: data.draw(st.integers(0, len(wire)))] if kind == "truncated" else wire
        encoding = None
        if payload is not None:
            encoding = data.draw(
                st.sampled_from(
                    [
                        "",
                        codec.JSON,
                        codec.encoding_for(target),
                        "text/plain",
                        codec.encoding_for(pb.Event),
                    ]
                ),
                label="encoding",
            )
            if kind == "json" and data.draw(st.booleans()):
                encoding = codec.JSON
        params = data.draw(parameters(), label="parameters")
        selector = f"{key}?{params}" if params else key
        answers = check_answers(
            cell, cell.get(selector, payload, encoding), reply_type, concrete=True
        )
        answer = answers[0]
        parsed = dict(zenoh.Parameters(params)) if params else {}
        tally.cases += 1
        if not answer.ok:
            tally.outcomes[pb.ErrorReply.Code.Name(answer.error.code)] += 1
            assert store_snapshot(cell.store_path) == baseline["digest"], (
                f"a refused query changed the store: {name} {selector!r}"
            )
            return
        tally.outcomes["ok"] += 1
        wrong = violations_of_parameters(name, parsed, encoding not in (None, ""))
        assert not wrong, f"{selector!r}: parameters {wrong} should have been refused"
        reply = codec.decode(answer.payload, answer.encoding, reply_type)
        if name == "skill" and parsed.get("version"):
            assert reply.summary.version == int(parsed["version"])
        if name in ("skill", "demos", "demos_of") and parsed.get("delete"):
            pytest.fail(f"hostile delete {selector!r} succeeded")
        # Accepted actions (a START of a valid tool, a stop with nothing moving) may write.
        baseline["digest"] = store_snapshot(cell.store_path)

    prop()
    internal = cell.events.of_kind("query.internal_error", events_before)
    assert internal == [], [e.message for e in internal[:3]]
    assert cell.alive()
    report_cases("queries.hostile_payloads", tally.cases, **dict(tally.outcomes))
    assert tally.outcomes["BAD_REQUEST"] > 0


def test_odd_names_and_wildcards_never_act_and_never_crash(cell: InProcessService):
    keys = cell.keys
    tally = Tally()
    digest = {"value": store_snapshot(cell.store_path)}
    events_before = cell.events.mark()
    templates = [
        "skills/{}",
        "skills/{}/learn",
        "skills/{}/execute",
        "demos/{}",
        "skills/{}?delete=1",
        "demos/{}?delete=999",
        "skills/{}?version=1",
    ]
    wildcards = [
        "**",
        "*/record",
        "skills/*",
        "skills/**",
        "skills/*/learn",
        "skills/*/execute",
        "demos/*",
        "demos/**",
        "skills/pa$*",
        "robot/*",
        "*/*/*",
        "**?delete=1",
        "skills/*?delete=1",
        "demos/*?delete=1",
        "demos?delete=x",
    ]

    @PROPERTY_SETTINGS
    @given(
        template=st.sampled_from(templates),
        name=ODD_NAMES.filter(valid_chunk),
        wildcard=st.sampled_from(wildcards),
        use_wildcard=st.booleans(),
    )
    def prop(template: str, name: str, wildcard: str, use_wildcard: bool) -> None:
        path = wildcard if use_wildcard else template.format(name)
        selector = f"{keys.prefix}/{path}"
        concrete = "*" not in selector and "$" not in selector
        if concrete and name.startswith("@"):
            # A verbatim chunk: Zenoh wildcards (the queryables' skills/*) never match it.
            assert cell.get(selector) == []
            tally.cases += 1
            return
        answers = check_answers(cell, cell.get(selector), pb.Skill, concrete=concrete)
        tally.cases += 1
        for answer in answers:
            tally.outcomes["ok" if answer.ok else pb.ErrorReply.Code.Name(answer.error.code)] += 1
        legitimate = not use_wildcard and template == "skills/{}?delete=1" and name == SKILL
        if legitimate:  # deletes version 1 the first time, NOT_FOUND afterwards
            digest["value"] = store_snapshot(cell.store_path)
            return
        assert store_snapshot(cell.store_path) == digest["value"], f"{selector!r} changed it"

    prop()
    # The one legitimate delete in the list ("skills/paint?delete=1") is the only change.
    versions = [s.version for s in cell.client.skills(all_versions=True).skills]
    assert versions in ([1, 2], [2]), versions
    assert_seeded_demos_intact(cell)
    assert cell.events.of_kind("query.internal_error", events_before) == []
    assert cell.alive()
    report_cases("queries.names_wildcards", tally.cases, **dict(tally.outcomes))


def test_huge_and_negative_numbers_in_requests_are_refused_clearly(cell: InProcessService):
    keys = cell.keys
    digest = store_snapshot(cell.store_path)
    cases = [
        (f"{keys.skill(SKILL)}?version=99999999999999999999", "version"),
        (f"{keys.skill(SKILL)}?version=-1", "negative"),
        (f"{keys.skill(SKILL)}?version=١", "version"),
        (f"{keys.demos}?delete=99999999999999999999", "delete"),
        (f"{keys.skill(SKILL)}?delete=9223372036854775808", "delete"),
    ]
    for selector, word in cases:
        [answer] = cell.get(selector)
        assert not answer.ok, selector
        assert answer.error.code == pb.ErrorReply.BAD_REQUEST, (selector, answer.error)
        assert word in answer.error.message, (selector, answer.error.message)
    learn = pb.LearnRequest(demo_ids=[2**64 - 1], options={"n_symbols": "1e400"})
    for request in (learn, pb.LearnRequest(options={"n_symbols": "-5"})):
        payload, encoding = codec.encode(request)
        [answer] = cell.get(keys.learn(SKILL), payload, encoding)
        assert not answer.ok and answer.error.code == pb.ErrorReply.BAD_REQUEST, answer
    assert store_snapshot(cell.store_path) == digest
    assert cell.alive()
    report_cases("queries.huge_numbers", len(cases) + 2)


def assert_seeded_demos_intact(cell: InProcessService) -> None:
    states = {d.id: pb.DemoState.Name(d.state) for d in cell.client.demos(SKILL).demos}
    for state, ids in cell.seeded.items():  # type: ignore[attr-defined]
        assert [states.get(i) for i in ids] == [state.upper()] * len(ids)


def test_seeded_data_is_served_unchanged_after_the_storm(cell: InProcessService):
    assert_seeded_demos_intact(cell)
    skill = cell.client.skill(SKILL, trajectory=True)
    assert len(skill.trajectory.times) in (40, 60)
    assert len(cell.ctx.store.load_demonstration(cell.seeded["complete"][0]).times) == 30


LEARN_FIELDS = [
    "features",
    "n_symbols",
    "n_keypoint_clusters",
    "min_dwell_s",
    "keypoint_time_band",
    "velocity_window_s",
    "context",
    "context_step",
    "continuous",
    "observation_transitions",
    "l2",
    "crf_max_iter",
    "decode",
    "run_hmm",
    "n_jobs",
    "dtw_band",
    "points_per_segment",
    "colour",
]
OPTION_TEXT = (
    st.sampled_from(
        [
            "5",
            "null",
            "2.5",
            "1e400",
            "-1",
            "0",
            "true",
            '"no"',
            "[1]",
            "{}",
            "NaN",
            "Infinity",
            "100000",
            "1000000000",
            '"pos,vel"',
            '"pos,acc"',
            "16",
            "0.5",
            '"viterbi"',
        ]
    )
    | ODD_TEXT
)


def test_learn_options_of_any_type_and_size_are_refused_or_safe(cell: InProcessService):
    keys = cell.keys
    digest = store_snapshot(cell.store_path)
    tally = Tally()

    @PROPERTY_SETTINGS
    @given(
        options=st.dictionaries(st.sampled_from(LEARN_FIELDS), OPTION_TEXT, max_size=4),
        task=st.sampled_from(["", "painting", "peening", "welding"]) | ODD_TEXT,
        features=st.sampled_from(["", "pos", "pos,vel", "all", "acc", ","]) | ODD_TEXT,
        fmt=st.sampled_from(list(codec.WireFormat)),
    )
    def prop(options: dict[str, str], task: str, features: str, fmt: codec.WireFormat) -> None:
        request = pb.LearnRequest(options=options, task=task, features=features)
        payload, encoding = codec.encode(request, fmt)
        [answer] = check_answers(
            cell, cell.get(keys.learn(SKILL), payload, encoding), pb.LearnReport, concrete=True
        )
        # Two complete demos: a valid request fails for too few demos, never reaches a worker.
        assert not answer.ok
        assert answer.error.code in (pb.ErrorReply.BAD_REQUEST, pb.ErrorReply.FAILED)
        if answer.error.code == pb.ErrorReply.FAILED:
            assert "complete demo" in answer.error.message
        tally.cases += 1
        tally.outcomes[pb.ErrorReply.Code.Name(answer.error.code)] += 1

    prop()
    assert store_snapshot(cell.store_path) == digest
    report_cases("queries.learn_options", tally.cases, **dict(tally.outcomes))


@pytest.mark.parametrize(
    "options",
    [
        {"features": "5"},
        {"features": "null"},
        {"n_symbols": "2.5"},
        {"n_symbols": "1e400"},
        {"n_symbols": "100000000"},
        {"crf_max_iter": "-1"},
        {"n_jobs": "0"},
        {"n_jobs": "100000"},
        {"points_per_segment": "1000000000"},
        {"context": "1000000"},
        {"velocity_window_s": "-1"},
        {"min_dwell_s": "NaN"},
        {"l2": '"x"'},
        {"run_hmm": '"no"'},
    ],
)
def test_learn_options_that_would_crash_or_exhaust_the_worker_are_bad_requests(
    cell: InProcessService, options: dict[str, str]
):
    payload, encoding = codec.encode(pb.LearnRequest(options=options))
    [answer] = cell.get(cell.keys.learn(SKILL), payload, encoding)
    assert not answer.ok and answer.error.code == pb.ErrorReply.BAD_REQUEST, answer
    assert next(iter(options)) in answer.error.message
