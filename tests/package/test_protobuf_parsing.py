"""No protobuf message is parsed into twice (issue 25's soak).

With the upb backend, ``message.ParseFromString(data)`` (and ``MergeFromString``) allocates the
parsed fields in the message's arena, which only grows until the message is freed: a scratch
message reused for every incoming sample keeps every sample's memory (+457 bytes a JointState;
the service's RSS grew ~12 MB a minute at the robot's 500 Hz). ``Type.FromString(data)``, or a
``Type()`` made right before the parse, gives each sample its own message.

The rule checked on every module of the four packages: the receiver of a ``ParseFromString`` /
``MergeFromString`` call is a local name bound in the same function and, inside a loop, in the
same loop body to a new object (not an attribute or an alias of one, not a closure's or a
loop's outer variable).
"""

from __future__ import annotations

import ast
from pathlib import Path

from test_import_graph import module_files

PARSES = {"ParseFromString", "MergeFromString"}
SCOPES = (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda, ast.Module)
LOOPS = (ast.For, ast.AsyncFor, ast.While)


def _fresh_names(nodes: list[ast.AST]) -> set[str]:
    """Names that assignments among ``nodes`` bind to a new object (a call such as ``Type()``;
    not an alias of an attribute or of another name), not descending into nested functions."""
    names: set[str] = set()
    stack = list(nodes)
    while stack:
        node = stack.pop()
        if isinstance(node, ast.Assign | ast.AnnAssign) and node.value is not None:
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            for target in targets:
                pairs = [(target, node.value)]
                if isinstance(target, ast.Tuple) and isinstance(node.value, ast.Tuple):
                    pairs = list(zip(target.elts, node.value.elts, strict=False))
                for name, value in pairs:
                    if isinstance(name, ast.Name) and isinstance(value, ast.Call):
                        names.add(name.id)
        if not isinstance(node, SCOPES):
            stack.extend(ast.iter_child_nodes(node))
    return names


def reused_parses(path: Path) -> list[str]:
    """``file:line receiver`` of every parse into a message that outlives one parse."""
    tree = ast.parse(path.read_text(), filename=str(path))
    found = []

    def visit(node: ast.AST, owner: list[ast.AST]) -> None:
        # owner: the innermost loop or function body the node is in
        for child in ast.iter_child_nodes(node):
            inner = owner
            if isinstance(child, SCOPES) and not isinstance(child, ast.Module):
                inner = child.body if isinstance(child.body, list) else [child.body]
            elif isinstance(child, LOOPS):
                inner = child.body
            if (
                isinstance(child, ast.Call)
                and isinstance(child.func, ast.Attribute)
                and child.func.attr in PARSES
            ):
                receiver = child.func.value
                if not (isinstance(receiver, ast.Name) and receiver.id in _fresh_names(owner)):
                    found.append(f"{path.name}:{child.lineno} {ast.unparse(receiver)}")
            visit(child, inner)

    visit(tree, tree.body)
    return found


def test_no_message_is_parsed_into_twice():
    found = [hit for path in module_files().values() for hit in reused_parses(path)]
    assert found == [], f"a message parsed into more than once (use Type.FromString): {found}"


def test_the_rule_finds_a_reused_scratch_message(tmp_path):
    """The check itself: the soak's four patterns are found, a fresh message is not."""
    source = tmp_path / "patterns.py"
    source.write_text(
        "def callback(self, sample):\n"
        "    self._scratch.ParseFromString(sample)\n"
        "def loop(samples, Type):\n"
        "    state = Type()\n"
        "    for sample in samples:\n"
        "        state.ParseFromString(sample)\n"
        "def closure(Type):\n"
        "    scratch = Type()\n"
        "    def on_sample(sample):\n"
        "        scratch.MergeFromString(sample)\n"
        "    return on_sample\n"
        "def alias(self, sample):\n"
        "    report, received = self.report, self._received\n"
        "    received.ParseFromString(sample)\n"
        "def fine(samples, Type):\n"
        "    for sample in samples:\n"
        "        message = Type()\n"
        "        message.ParseFromString(sample)\n"
        "    return Type.FromString(sample)\n"
    )
    assert [hit.split()[0] for hit in reused_parses(source)] == [
        "patterns.py:2",
        "patterns.py:6",
        "patterns.py:10",
        "patterns.py:14",
    ]
