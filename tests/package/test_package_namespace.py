"""The installed namespace: every package exports its public API, the README's example runs."""

from __future__ import annotations

import importlib
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = [
    "skillcell.learning",
    "skillcell.robot",
    "skillcell.proto",
    "skillcell.service",
    "skillcell.service.executor",
    "skillcell.service.ros2",
    "skillcell.service.sim",
]


def python_blocks(markdown: Path) -> list[str]:
    return re.findall(r"```python\n(.*?)```", markdown.read_text(), flags=re.S)


@pytest.mark.parametrize("package", PACKAGES)
def test_every_exported_name_resolves(package: str) -> None:
    module = importlib.import_module(package)
    assert module.__all__, f"{package} exports nothing"
    for name in module.__all__:
        value = getattr(module, name)
        assert value is not None, f"{package}.{name}"
        assert name in dir(module)


def test_old_top_level_names_are_gone() -> None:
    # ``proto`` is proto-plus's import name too: skillcell must not install a top-level one.
    code = (
        "import importlib.util as u;"
        "print([n for n in ('learning', 'robot', 'service', 'proto') if u.find_spec(n)])"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd="/", capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == "[]"


def test_dotted_names_in_readme_and_docs_resolve() -> None:
    texts = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    names = set()
    for text in texts:
        names |= set(
            re.findall(r"\bskillcell\.(?:learning|robot|proto|service)(?:\.\w+)+", text.read_text())
        )
    assert names, "README and docs name no skillcell.* object"
    for dotted in sorted(names):
        parts = dotted.split(".")
        # The longest importable module prefix, then attributes below it.
        for split in range(len(parts), 1, -1):
            try:
                obj = importlib.import_module(".".join(parts[:split]))
            except ModuleNotFoundError:
                continue
            for attr in parts[split:]:
                obj = getattr(obj, attr)
            break
        else:
            pytest.fail(f"{dotted} does not resolve")


def test_readme_python_example_runs_as_written(tmp_path: Path) -> None:
    (block,) = python_blocks(ROOT / "README.md")
    script = tmp_path / "example.py"
    script.write_text(block)
    # Run from an empty folder: the example must not depend on the checkout being the cwd.
    out = subprocess.run(
        [sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0, out.stderr[-3000:]
    cr, shape = out.stdout.split(maxsplit=1)
    assert 0.5 < float(cr) <= 1.0
    assert shape.strip().endswith(", 3)")


def test_the_component_list_in_the_docs_is_the_services():
    # docs/service.md shows service/node/components.py's list; it went stale twice.
    from skillcell.service.node.components import COMPONENTS

    text = (ROOT / "docs" / "service.md").read_text()
    shown = re.search(r"COMPONENTS: list\[ComponentFactory\] = \[(.*?)\]", text, flags=re.S)
    assert shown, "docs/service.md no longer shows the component list"
    names = [name.strip() for name in shown.group(1).split(",") if name.strip()]
    assert names == [factory.__name__ for factory in COMPONENTS]
