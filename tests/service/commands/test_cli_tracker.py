"""``skillcell tracker`` as a person runs it, on libmotioncapture's mock, against a service."""

from __future__ import annotations

import io
import json
from collections.abc import Iterator

import pytest

from harness.running import Running, running_service
from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.cli import main


@pytest.fixture(scope="module")
def cell(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Running]:
    with running_service(tmp_path_factory.mktemp("tracker_cli")) as running:
        yield running


def run(cell: Running, *argv: str) -> list[str]:
    endpoint = cell.ctx.config.zenoh.listen[0]
    args = ["tracker", "--system", "mock", "--body", "wand=tool1", "--rate", "100"]
    return [*args, "--connect", endpoint, "--json", *argv]


def messages(out: str) -> list[dict]:
    return [json.loads(line) for line in out.splitlines() if line.startswith("{")]


def test_scripted_demos_are_recorded(cell: Running, capsys):
    assert main(run(cell, "--skill", "still", "--demos", "2", "--seconds", "0.4",
                    "--pause", "0.1")) == 0  # fmt: skip
    said = messages(capsys.readouterr().out)
    stopped = [m["stopped"] for m in said if "stopped" in m]
    assert [s["state"] for s in stopped] == ["COMPLETE", "COMPLETE"]
    assert all(int(s["demo"]["n_samples"]) > 5 for s in stopped)
    final = said[-1]["status"]
    assert final["system"] == "mock" and final["bodies"] == "wand=tool1"


def test_keyboard_commands_start_and_discard(cell: Running, capsys, monkeypatch):
    monkeypatch.setattr("sys.stdin", io.StringIO("start\ndance\ndiscard\nquit\n"))
    assert main(run(cell, "--skill", "oops", "--control", "stdin")) == 0
    said = messages(capsys.readouterr().out)
    assert "started" in said[2] and "unknown command" in said[3]
    assert said[4]["discarded"]["state"] == "DISCARDED"
    assert [d.state for d in cell.client.demos("oops").demos] in ([], [pb.DISCARDED])


def test_bad_settings_and_an_unreachable_system_say_why(cell: Running, capsys):
    assert main(run(cell, "--demos", "1")) == 2  # no skill
    assert "--skill" in capsys.readouterr().err
    assert main(run(cell, "--axes", "x,y,-z", "--skill", "s", "--demos", "1")) == 2
    assert "mirror" in capsys.readouterr().err
    # Qualisys RT on a loopback port where nothing listens: the library's error, exit 1.
    argv = ["tracker", "--system", "qualisys", "--host", "127.0.0.1", "--body", "a",
            "--control", "none", "--connect", cell.ctx.config.zenoh.listen[0]]  # fmt: skip
    assert main(argv) == 1
    assert "cannot connect to qualisys at 127.0.0.1" in capsys.readouterr().err
