"""Imports point one way (docs/design.md, "Packages and imports").

``schemas`` <- ``control`` <- {``sim_robot``, ``agent``, ``master``}; ``control`` has no
middleware (no zenoh, no pyserial); ``sim_robot``, ``agent`` and ``master`` never import one
another; the operator tools are no part of the agent; no product package imports the
benchmarks (``fleet.bench``); nothing but the CLI's lazy ``fleet ros2`` registration and the
agent's lazy ``ros2:`` link (``fleet.ros2.link``, inside a function of ``agent/transport.py``)
imports the ROS 2 package (``fleet.ros2``), and no package but it and the benchmarks imports
rclpy.
Every import counts, at module level or inside a function.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "fleet"

# package -> the top-level modules (fleet.X or third-party) it must never import.
FORBIDDEN: dict[str, tuple[str, ...]] = {
    "schemas": (
        "fleet.control",
        "fleet.bus",
        "fleet.sim_robot",
        "fleet.agent",
        "fleet.tools",
        "fleet.master",
        "fleet.runner",
        "fleet.observe",
        "fleet.security",
        "fleet.bench",
        "zenoh",
        "serial",
    ),
    "control": (
        "fleet.bus",
        "fleet.sim_robot",
        "fleet.agent",
        "fleet.tools",
        "fleet.master",
        "fleet.runner",
        "fleet.observe",
        "fleet.security",
        "fleet.bench",
        "zenoh",
        "serial",
    ),
    "bus": (
        "fleet.control",
        "fleet.sim_robot",
        "fleet.agent",
        "fleet.tools",
        "fleet.master",
        "fleet.runner",
        "fleet.observe",
        "fleet.bench",
        "serial",
    ),
    "sim_robot": (
        "fleet.agent",
        "fleet.tools",
        "fleet.master",
        "fleet.runner",
        "fleet.observe",
        "fleet.bench",
    ),
    "agent": (
        "fleet.master",
        "fleet.sim_robot",
        "fleet.tools",
        "fleet.runner",
        "fleet.observe",
        "fleet.bench",
    ),
    "master": (
        "fleet.agent",
        "fleet.sim_robot",
        "fleet.tools",
        "fleet.runner",
        "fleet.observe",
        "fleet.bench",
    ),
    "tools": (
        "fleet.agent",
        "fleet.master",
        "fleet.sim_robot",
        "fleet.runner",
        "fleet.observe",
        "fleet.bench",
    ),
    "observe": ("fleet.agent", "fleet.tools", "fleet.master", "fleet.runner", "fleet.bench"),
    # Benchmarks sit on top of everything; no product package imports them.
    "runner": ("fleet.bench",),
    "security": ("fleet.bench",),
    "ros2": ("fleet.bench", "fleet.agent", "fleet.master", "fleet.sim_robot", "fleet.runner"),
}
# The ROS 2 bridge and rclpy stay out of every other product package (control above all).
for _package, _forbidden in FORBIDDEN.items():
    if _package != "ros2":
        FORBIDDEN[_package] = (*_forbidden, "fleet.ros2", "rclpy")


def _imports(path: Path) -> list[tuple[int, str]]:
    """(line, module) of every absolute import in ``path``."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.append((node.lineno, node.module))
    return found


# (file, module) imports allowed over FORBIDDEN, and only inside a function (lazily): the
# agent opens a ROS 2 robot's link only when its config says ``ros2:``.
LAZY_ALLOWED = {("agent/transport.py", "fleet.ros2.link")}


def _lazy_imports(path: Path) -> set[tuple[int, str]]:
    """(line, module) of the absolute imports inside a function of ``path``."""
    found = set()
    for fn in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            for node in ast.walk(fn):
                if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                    found.add((node.lineno, node.module))
    return found


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_package_imports_point_one_way(package: str) -> None:
    files = sorted((SRC / package).rglob("*.py"))
    assert files, f"no package fleet.{package}"
    problems = [
        f"{path.relative_to(SRC.parent)}:{line}: fleet.{package} imports {module}"
        for path in files
        for line, module in _imports(path)
        if any(module == bad or module.startswith(bad + ".") for bad in FORBIDDEN[package])
        and not (
            (str(path.relative_to(SRC)), module) in LAZY_ALLOWED
            and (line, module) in _lazy_imports(path)
        )
    ]
    assert not problems, "\n".join(problems)


# Top-level modules every package may import: they import nothing of the project's but the
# root error class, and no middleware.
BASE_MODULES = {"errors.py": ("fleet.",), "signals.py": ("fleet.",)}


@pytest.mark.parametrize("name", sorted(BASE_MODULES))
def test_base_modules_import_no_package(name: str) -> None:
    problems = [
        f"fleet/{name}:{line}: imports {module}"
        for line, module in _imports(SRC / name)
        if module.startswith(BASE_MODULES[name]) or module in ("zenoh", "serial")
    ]
    assert not problems, "\n".join(problems)


def test_only_the_cli_imports_the_ros2_bridge() -> None:
    product = [p for p in SRC.glob("*.py") if p.name != "cli.py"]
    problems = [
        f"{path.relative_to(SRC.parent)}:{line}: imports {module}"
        for path in product
        for line, module in _imports(path)
        if module.split(".")[0] == "rclpy"
        or module == "fleet.ros2"
        or module.startswith("fleet.ros2.")
    ]
    assert not problems, "\n".join(problems)


def test_only_the_cli_imports_the_benchmarks() -> None:
    product = [p for p in SRC.glob("*.py") if p.name != "cli.py"]
    problems = [
        f"{path.relative_to(SRC.parent)}:{line}: imports {module}"
        for path in product
        for line, module in _imports(path)
        if module == "fleet.bench" or module.startswith("fleet.bench.")
    ]
    assert not problems, "\n".join(problems)
