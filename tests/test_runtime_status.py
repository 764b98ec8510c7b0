"""The runtime's status answers for the commands already answered, not for the last period's copy."""

from __future__ import annotations

from pathlib import Path

import pytest

from smad.board.virtual import VirtualBoard
from smad.config import load_config
from smad.control.registry import make_controller
from smad.emulation.scenario import Scenario
from smad.loop.results import CommandError
from smad.runtime.service import Runtime


class _Recorder:
    def __init__(self, path: Path) -> None:
        self.path = path
        self.closed = False

    def stats(self) -> dict[str, int]:
        return {"periods": 0}

    def close(self) -> None:
        self.closed = True


def test_status_shows_record_stop_before_the_next_period(tmp_path: Path) -> None:
    """A client that had record-stop answered and reads status at once (within the same 40 ms period)
    must see no recording; the old published path made `smad identify plan` stop it a second time."""
    cfg = load_config()
    made: list[_Recorder] = []

    def factory(label: str | None) -> _Recorder:
        made.append(_Recorder(tmp_path / f"{label or 'session'}.h5"))
        return made[-1]

    rt = Runtime(cfg, VirtualBoard(cfg, Scenario()), make_controller(cfg, "priming"), recorder_factory=factory)
    rt._state["recording"] = None             # what the last period published
    path = rt.command("record-start", {"label": "run"})["path"]
    assert rt.status()["recording"] == path   # no period has run since
    rt._state["recording"] = path             # a period published it
    assert rt.command("record-stop", {}) == {"path": path} and made[0].closed
    assert rt.status()["recording"] is None   # ... and no period has run since the stop
    with pytest.raises(CommandError) as exc:
        rt.command("record-stop", {})
    assert "not recording" in exc.value.message
