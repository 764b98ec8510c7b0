"""The controller contract: callers use only what the Controller protocol declares, and every
controller in the registry provides all of it (the registry is the one list of names)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from smad.control.base import Command, Controller, State
from smad.control.registry import controller_names, make_controller

SMAD = Path(__file__).resolve().parent.parent / "smad"
CALLERS = ["loop", "sim", "runtime", "experiments", "daemon", "cli", "bench"]
CONFIG_NAMES = {"cfg", "config", "_cfg", "base_cfg"}   # cfg.controller is the config section, not the object
# modules that run exact controller types on purpose and read their internals: sim/steady_rows.py is the
# compiled steady step of `priming`, `priming-thesis` and `no-priming` (exact types, STEADY_TYPES); any
# other controller, a subclass included, takes the per-row path, which uses only the protocol
SPECIALISED = {"sim/steady_rows.py"}


def _protocol_members() -> set[str]:
    members = set(getattr(Controller, "__annotations__", {}))
    members |= {n for n, v in vars(Controller).items() if callable(v) and not n.startswith("_")}
    return members


def _is_controller(node: ast.expr) -> bool:
    if isinstance(node, ast.Name):
        return node.id == "controller"
    if isinstance(node, ast.Attribute) and node.attr == "controller":
        base = node.value
        while isinstance(base, ast.Attribute):
            if base.attr in CONFIG_NAMES:
                return False
            base = base.value
        return not (isinstance(base, ast.Name) and base.id in CONFIG_NAMES)
    return False


def _uses() -> dict[str, list[str]]:
    used: dict[str, list[str]] = {}
    for part in CALLERS:
        for path in sorted((SMAD / part).rglob("*.py")):
            if path.relative_to(SMAD).as_posix() in SPECIALISED:
                continue
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.Attribute) and _is_controller(node.value):
                    used.setdefault(node.attr, []).append(f"{path.relative_to(SMAD.parent)}:{node.lineno}")
                elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
                      and node.func.id in {"getattr", "hasattr", "setattr"} and len(node.args) >= 2
                      and _is_controller(node.args[0]) and isinstance(node.args[1], ast.Constant)):
                    used.setdefault(node.args[1].value, []).append(f"{path.relative_to(SMAD.parent)}:{node.lineno}")
    return used


def test_callers_use_only_declared_members() -> None:
    used = _uses()
    assert {"step", "state", "accepts", "fault_reason"} <= set(used)     # the scan sees the period layer
    undeclared = {k: v for k, v in used.items() if k not in _protocol_members()}
    assert undeclared == {}, f"members used on controllers but not declared in Controller: {undeclared}"


@pytest.mark.parametrize("name", controller_names())
def test_every_registered_controller_provides_the_protocol(cfg, name: str) -> None:
    ctl = make_controller(cfg, name)
    assert isinstance(ctl, Controller) and ctl.name == name
    for member in _protocol_members():
        assert hasattr(ctl, member), f"{name} lacks {member}"
    assert ctl.state is State.IDLE and ctl.fault_reason is None
    assert ctl.accepts(Command.RELEASE) is not None                       # nothing to release in IDLE
    ctl.fault("test")
    assert ctl.state is State.FAULT and ctl.fault_reason == "test"
    assert ctl.accepts(Command.ARM) is not None
    ctl.reset()
    assert ctl.state is State.IDLE and ctl.fault_reason is None
