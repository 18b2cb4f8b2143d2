"""The README's house, floor by floor, checked on the source with ast.

A module imports only modules on its own floor or below; the core (floors 1-3) never imports
pymavlink or rerun. A new module gets the floor of the first pattern it matches in FLOORS: a new
module in ``companion/`` is a leaf (floor 1) unless a pattern says otherwise.
"""

from __future__ import annotations

import ast
from fnmatch import fnmatch
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
PACKAGES = ("companion", "sim_bridge", "tools")
IO_LIBRARIES = ("pymavlink", "rerun")
CORE_TOP_FLOOR = 3

# First match wins; patterns are paths relative to the repository root (fnmatch, '*' spans '/').
FLOORS: tuple[tuple[str, int], ...] = (
    ("companion/__main__.py", 5), ("sim_bridge/__main__.py", 5), ("tools/*", 5),
    ("companion/__init__.py", 1), ("sim_bridge/__init__.py", 1), ("companion/link/__init__.py", 1),
    ("companion/link/settings.py", 1),      # the [link] section: a dataclass, no pymavlink
    ("companion/link/*", 4), ("companion/node*", 4), ("companion/recorder*", 4),
    ("sim_bridge/world.py", 2), ("sim_bridge/*", 4),
    ("companion/guidance/*", 2), ("companion/control/*", 2),
    ("companion/pilot*", 3), ("companion/settings.py", 3), ("companion/kernels.py", 3),
    ("companion/*", 1),
)


def floor_of(rel: str) -> int:
    for pattern, floor in FLOORS:
        if fnmatch(rel, pattern):
            return floor
    raise AssertionError(f"{rel}: no floor in FLOORS")


def module_file(module: str) -> str | None:
    """The repository path of a project module (``a.b`` -> ``a/b.py`` or ``a/b/__init__.py``)."""
    parts = module.split(".")
    for rel in ("/".join(parts) + ".py", "/".join(parts) + "/__init__.py"):
        if (REPO / rel).is_file():
            return rel
    return None


def imports_of(rel: str, source: str) -> list[tuple[int, str]]:
    """(line, absolute module) of every import in a file, relative ones resolved, ``from a import b``
    giving ``a.b`` when that is a module and ``a`` otherwise."""
    package = Path(rel).parts[:-1]
    found = []
    for node in ast.walk(ast.parse(source, rel)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package[: len(package) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            for a in node.names:
                sub = f"{base}.{a.name}"
                found.append((node.lineno, sub if module_file(sub) else base))
    return found


SOURCES = sorted(p for pkg in PACKAGES for p in (REPO / pkg).rglob("*.py"))


def test_that_every_source_file_has_a_floor():
    assert len(SOURCES) > 30
    for p in SOURCES:
        floor_of(p.relative_to(REPO).as_posix())


def violations(rel: str, source: str) -> list[str]:
    floor = floor_of(rel)
    wrong = []
    for line, module in imports_of(rel, source):
        top = module.split(".")[0]
        if floor <= CORE_TOP_FLOOR and top in IO_LIBRARIES:
            wrong.append(f"{rel}:{line} (floor {floor}, core) imports {module}")
        if top in PACKAGES and (target := module_file(module)) is not None and floor_of(target) > floor:
            wrong.append(f"{rel}:{line} (floor {floor}) imports {module} (floor {floor_of(target)})")
    return wrong


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: p.relative_to(REPO).as_posix())
def test_that_a_module_imports_only_its_own_floor_and_those_below(path):
    wrong = violations(path.relative_to(REPO).as_posix(), path.read_text())
    assert not wrong, "\n".join(wrong) + "\n(move the import, or the module's floor in FLOORS and the README)"


def test_that_the_checker_catches_upward_and_io_imports():
    # The rule applied to made-up sources, independent of today's tree.
    assert violations("companion/pilot.py", "from companion.node import Node\nimport rerun as rr\n") == [
        "companion/pilot.py:1 (floor 3) imports companion.node (floor 4)",
        "companion/pilot.py:2 (floor 3, core) imports rerun"]
    assert violations("companion/guidance/x.py", "from ..link import decode\nfrom . import avoidance\n") == [
        "companion/guidance/x.py:1 (floor 2) imports companion.link.decode (floor 4)"]
    assert violations("companion/geometry.py", "from pymavlink import mavutil\n") == [
        "companion/geometry.py:1 (floor 1, core) imports pymavlink"]
    assert violations("companion/node.py", "from companion import pilot, qp\nimport pymavlink\n") == []
