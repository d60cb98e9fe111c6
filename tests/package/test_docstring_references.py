"""Every dotted name a docstring or comment cross-references resolves to something that exists.

A rename moves code but not the prose about it: before this test, about twenty references still
used names from before the ``skillcell.`` namespace (``robot.handeye…``) and some pointed to
methods that had gone. Checked, in every module of the four packages:

- Sphinx roles in docstrings (``:mod:``, ``:func:``, ``:class:``, ``:meth:``, ``:data:``,
  ``:attr:``, ``:exc:``): absolute ``skillcell.…`` targets, targets relative to the module's
  package (``.context``, ``..robot``) and bare targets, resolved in the module's own namespace
  first, then as an importable module (``numpy.linalg``), then as a builtin;
- any ``skillcell.…`` dotted name written anywhere in the file (docstrings, comments, strings).

A bare target must not start with a folder name (``robot.plan``): that spelling is the old one,
and it only resolves when the repository root happens to be on ``sys.path``.
"""

from __future__ import annotations

import ast
import builtins
import importlib
import inspect
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
FOLDERS = {"learning": "skillcell.learning", "robot": "skillcell.robot",
           "proto": "skillcell.proto", "service": "skillcell.service"}  # fmt: skip
ROLE = re.compile(r":(?:mod|func|class|meth|data|attr|exc|obj):`~?(\.{0,3}[A-Za-z_][\w.]*)`")
# skillcell.<folder>... only: skillcell.sqlite is a file, skillcell.v1.* a protobuf package.
ABSOLUTE = re.compile(r"(?<![\w./])skillcell\.(?:learning|robot|proto|service)(?:\.[A-Za-z_]\w*)*")


def modules() -> list[tuple[str, Path]]:
    found = []
    for folder, package in FOLDERS.items():
        for path in sorted((ROOT / folder).rglob("*.py")):
            if path.name.endswith("_pb2.py"):
                continue
            parts = path.relative_to(ROOT / folder).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            found.append((".".join((package, *parts)), path))
    return found


def docstrings(tree: ast.Module) -> list[tuple[str, str]]:
    """(docstring, the dotted scope it belongs to: '' for the module, 'Class' for a class)."""
    found = [(ast.get_docstring(tree) or "", "")]

    def visit(node: ast.AST, scope: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef):
                inner = f"{scope}.{child.name}".lstrip(".")
                found.append((ast.get_docstring(child) or "", inner))
                visit(child, inner if isinstance(child, ast.ClassDef) else scope)

    visit(tree, "")
    return found


def _has(obj: object, name: str) -> bool:
    if hasattr(obj, name):
        return True
    fields = getattr(obj, "__dataclass_fields__", {}) or {}
    annotations = getattr(obj, "__annotations__", {}) if isinstance(obj, type) else {}
    if name in fields or name in annotations:
        return True
    if isinstance(obj, type):  # an instance attribute the class assigns (self.inbox = ...)
        try:
            source = inspect.getsource(obj)
        except (OSError, TypeError):
            return False
        return re.search(rf"self\.{re.escape(name)}\b\s*[:=]", source) is not None
    return False


def resolve(dotted: str) -> bool:
    """Import the longest module prefix of ``dotted``, then walk the rest as attributes."""
    parts = dotted.split(".")
    for cut in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:cut]))
        except ImportError:
            continue
        for name in parts[cut:]:
            if not _has(obj, name):
                return False
            obj = getattr(obj, name, None)
        return True
    return False


def resolves_from(module: str, is_package: bool, scope: str, target: str) -> bool:
    if target.startswith("."):
        level = len(target) - len(target.lstrip("."))
        anchor = module.split(".") if is_package else module.split(".")[:-1]
        anchor = anchor[: len(anchor) - (level - 1)] if level > 1 else anchor
        rest = target.lstrip(".")
        # Sphinx looks a relative name up in the current module too (``.Recorder.start``).
        return resolve(".".join([*anchor, rest])) or resolve(f"{module}.{rest}")
    if target.startswith("skillcell."):
        return resolve(target)
    if target.split(".")[0] in FOLDERS:
        return False  # the pre-namespace spelling: write skillcell.<folder>...
    candidates = [f"{module}.{target}"]
    if scope:  # a method's docstring may name a sibling method or the class's attribute
        owner = scope.split(".")[0]
        candidates.append(f"{module}.{owner}.{target}")
    if any(resolve(c) for c in candidates):
        return True
    return resolve(target) or hasattr(builtins, target.split(".")[0])


def unresolved(module: str, path: Path) -> list[str]:
    text = path.read_text()
    tree = ast.parse(text)
    is_package = path.name == "__init__.py"
    bad = []
    for doc, scope in docstrings(tree):
        for target in ROLE.findall(doc):
            if not resolves_from(module, is_package, scope, target.rstrip(".")):
                bad.append(f"{target} (in {scope or 'the module'}'s docstring)")
    for name in sorted(set(ABSOLUTE.findall(text))):
        if not resolve(name.rstrip(".")):
            bad.append(name)
    return bad


@pytest.mark.parametrize(("module", "path"), modules(), ids=[m for m, _ in modules()])
def test_every_cross_reference_resolves(module: str, path: Path) -> None:
    assert unresolved(module, path) == []


def test_the_check_catches_a_stale_name(tmp_path: Path) -> None:
    stale = tmp_path / "stale.py"
    stale.write_text(
        '"""See :func:`robot.plan.plan_motion`, :mod:`.no_such_module`,\n'
        ':class:`skillcell.service.node.context.NoSuchClass` and :meth:`Service.gone`."""\n'
        "# skillcell.service.recorder was the old name\n"
    )
    bad = unresolved("skillcell.service.node.stale", stale)
    assert bad == [
        "robot.plan.plan_motion (in the module's docstring)",
        ".no_such_module (in the module's docstring)",
        "skillcell.service.node.context.NoSuchClass (in the module's docstring)",
        "Service.gone (in the module's docstring)",
        "skillcell.service.node.context.NoSuchClass",
        "skillcell.service.recorder",
    ]
    good = tmp_path / "good.py"
    good.write_text(
        '"""See :func:`skillcell.robot.plan.plan_motion`, :mod:`.context`, :class:`Config`\n'
        'and :func:`numpy.linalg.norm`."""\nfrom skillcell.service.node.config import Config\n'
    )
    assert unresolved("skillcell.service.node.service", good) == []


DOCS = ["README.md", "benchmarks/README.md", *sorted(p.name for p in (ROOT / "docs").glob("*.md"))]
PATH = re.compile(
    r"(?<![\w/.])(?:learning|robot|proto|service|tests|benchmarks|tools|docs)/[\w/-]*\.(?:py|md)\b"
)

EXTERNAL = {"docs/design.md"}  # rmw_zenoh's design document, cited in docs/ros2.md


@pytest.mark.parametrize("doc", DOCS)
def test_every_path_a_document_names_exists(doc: str) -> None:
    path = ROOT / doc if "/" in doc or doc == "README.md" else ROOT / "docs" / doc
    named = set(PATH.findall(path.read_text()))
    missing = sorted(n for n in named - EXTERNAL if not (ROOT / n).exists())
    assert missing == []
