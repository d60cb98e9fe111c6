"""The design's "may import" table (shared/DESIGN.md, README "What is where"), checked.

Every import statement counts, lazy ones and those under ``TYPE_CHECKING`` included (see
:mod:`test_import_graph`). The rules:

- ``learning`` imports nothing of robot, proto or service (the method is a pure library);
- ``robot`` imports nothing of proto or service, and of learning only its data types;
- ``proto`` imports none of the other three;
- no real-cell module of ``service`` imports a stand-in (``service.sim``): only the stand-ins
  themselves and the commands that run one (``skillcell sim-robot``, ``sim-tracker``, ``demo``);
- the file formats (``service.files``) and the store (``service.storage``) import neither Zenoh
  nor the node nor a component (only each other, the batch checks they share with the recorder,
  the settings and the version): a file is written and read the same way with or without a
  running service.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
from test_import_graph import import_graph, imported_names, module_files

# What robot/ may take from learning/: the data types a skill and a demonstration are made of.
LEARNING_DATA_TYPES = {"skillcell.learning.skill", "skillcell.learning.demonstration"}
# Commands that run a stand-in for hardware (their whole point) may import service.sim.
STAND_IN_COMMANDS = {
    "skillcell.service.commands.driver",  # its sim kind
    "skillcell.service.commands.sim_robot",
    "skillcell.service.commands.sim_tracker",
    "skillcell.service.commands.showcase",
}
NO_NODE = ("skillcell.service.files", "skillcell.service.storage")
# All that files/ and storage/ may take from the service: each other, the batch checks the
# recorder shares with the file imports, the settings (plain dataclasses) and the version.
FILE_LAYER = (
    "skillcell.service.files",
    "skillcell.service.storage",
    "skillcell.service.ingest.batches",
    "skillcell.service.ingest.tracker_batch",
    "skillcell.service.node.config",
    "skillcell.service.trackers.frames",
    "skillcell.service.version",
)
# Packages whose __init__ is a docstring only (``from skillcell.service.ingest import ...``).
BARE_PACKAGES = {"skillcell.service.ingest", "skillcell.service.trackers", "skillcell.service.node"}


def _in(module: str, package: str) -> bool:
    return module == package or module.startswith(package + ".")


def violations(graph: dict[str, set[str]], third_party: dict[str, set[str]]) -> list[str]:
    """Every forbidden edge, as 'importer -> imported (rule)'."""
    found = []

    def forbid(module: str, target: str, rule: str) -> None:
        found.append(f"{module} -> {target} ({rule})")

    for module, targets in sorted(graph.items()):
        for target in sorted(targets):
            if _in(module, "skillcell.learning") and not _in(target, "skillcell.learning"):
                forbid(module, target, "learning imports only learning")
            if _in(module, "skillcell.robot"):
                if _in(target, "skillcell.service") or _in(target, "skillcell.proto"):
                    forbid(module, target, "robot imports no service or proto")
                if _in(target, "skillcell.learning") and target not in LEARNING_DATA_TYPES:
                    forbid(module, target, "robot takes only learning's data types")
            if _in(module, "skillcell.proto") and not _in(target, "skillcell.proto"):
                forbid(module, target, "proto imports only proto")
            stand_in_ok = _in(module, "skillcell.service.sim") or module in STAND_IN_COMMANDS
            if _in(target, "skillcell.service.sim") and not stand_in_ok:
                forbid(module, target, "no real-cell module imports a stand-in")
            no_node = any(_in(module, p) for p in NO_NODE)
            in_service = _in(target, "skillcell.service") and target != "skillcell.service"
            in_service = in_service and target not in BARE_PACKAGES
            if no_node and in_service and not any(_in(target, p) for p in FILE_LAYER):
                forbid(module, target, "files and storage import no node and no component")
    for module, names in sorted(third_party.items()):
        if any(_in(module, p) for p in NO_NODE) and "zenoh" in names:
            forbid(module, "zenoh", "files and storage import no Zenoh")
    return found


def third_party_imports() -> dict[str, set[str]]:
    """Module → the top-level names of everything it imports (zenoh, numpy, ...)."""
    found = {}
    for module, path in module_files().items():
        names = imported_names(path, module, path.name == "__init__.py")
        found[module] = {name.split(".")[0] for name in names}
    return found


def test_the_design_table_holds() -> None:
    assert violations(import_graph(), third_party_imports()) == []


@pytest.mark.parametrize(
    ("importer", "imported", "rule"),
    [
        ("skillcell.learning.crf", "skillcell.robot.ik", "learning imports only learning"),
        ("skillcell.robot.plan", "skillcell.service.node.events", "robot imports no service"),
        ("skillcell.robot.plan", "skillcell.learning.crf", "robot takes only learning's data"),
        ("skillcell.proto.codec", "skillcell.learning.skill", "proto imports only proto"),
        ("skillcell.service.executor.control", "skillcell.service.sim.robot", "stand-in"),
        ("skillcell.service.files.mcap_writer", "skillcell.service.node.context", "no node"),
        ("skillcell.service.files.mcap_export", "skillcell.service.library.component", "no node"),
    ],
)
def test_a_forbidden_import_fails(importer: str, imported: str, rule: str) -> None:
    graph = {importer: {imported}, imported: set()}
    (found,) = violations(graph, {})
    assert found.startswith(f"{importer} -> {imported} (") and rule.split()[0] in found


def test_a_file_writer_importing_zenoh_fails(tmp_path: Path) -> None:
    writer = tmp_path / "writer.py"
    writer.write_text("import zenoh\n")
    names = imported_names(writer, "skillcell.service.files.writer", False)
    module = "skillcell.service.files.writer"
    found = violations({module: set()}, {module: {n.split(".")[0] for n in names}})
    assert found == [f"{module} -> zenoh (files and storage import no Zenoh)"]
    assert ast.parse(writer.read_text())  # the file the check read is real Python
