"""Several wires on one board, end to end (issue 14): a real `smad run` on the virtual board with 2 and
4 channels, every command through the API with its `channel` argument."""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from smad.daemon.client import CommandRefused

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parent.parent
SETTINGS = ["environment.chamber.setpoint_c=0", "board.virtual.chamber_phase=0.25"]


def _states(st: dict[str, Any]) -> list[str]:
    return [c["state"] for c in st["channels"]]


def test_two_channels_arm_one_then_actuate_both_at_once(rig) -> None:
    d = rig.start(sets=SETTINGS, extra=["--config", str(ROOT / "config" / "two-wires.yaml")], record=False)
    st = d.status()
    assert [c["channel"] for c in st["channels"]] == [1, 2] and [c["name"] for c in st["channels"]] == \
        ["flexor", "extensor"]
    with d.client() as c:
        with pytest.raises(CommandRefused) as exc:            # a multi-channel daemon asks which
            c.request("arm")
        assert exc.value.code == "bad_value" and "drives 2 channels" in exc.value.message
        with pytest.raises(CommandRefused) as exc:
            c.request("arm", {"channel": 3})
        assert exc.value.code == "bad_value" and "no channel 3" in exc.value.message
        assert _states(c.request("status")) == ["IDLE", "IDLE"]   # refused: nothing changed

        c.request("arm", {"channel": 1})
        st = d.wait_for(lambda s: s["channels"][0]["state"] == "MAINTAIN", 15.0, "channel 1 in MAINTAIN")
        assert st["channels"][1]["state"] == "IDLE" and st["channels"][1]["duty"] == 0.0   # untouched
        assert st["state"] == "MAINTAIN"                       # the top level is channel 1's
        with pytest.raises(CommandRefused) as exc:             # one refusal refuses the whole command
            c.request("actuate", {"channel": [1, 2]})
        assert "channel 2" in exc.value.message
        assert _states(c.request("status"))[0] == "MAINTAIN"

        c.request("arm", {"channel": "extensor"})              # by name
        d.wait_for(lambda s: _states(s) == ["MAINTAIN", "MAINTAIN"], 15.0, "both channels in MAINTAIN")
        res = c.request("actuate", {"channel": [1, 2]})
        assert [x["state"] for x in res["channels"]] == ["ACTUATE", "ACTUATE"]
        assert res["channels"][0]["period_index"] == res["channels"][1]["period_index"]   # the same period
        time.sleep(0.5)
        st = c.request("status")
        assert _states(st) == ["ACTUATE", "ACTUATE"] and all(ch["duty"] > 0.0 for ch in st["channels"])
        c.request("release", {"channel": "all"})
    d.assert_loop_kept_time(d.status())
    assert d.shutdown() == 0


def test_four_channels_a_wire_break_on_channel_2_cuts_its_group_only(rig) -> None:
    # quad.yaml: groups [[1, 2], [3, 4]]; channel 2's wire breaks at 9 s board time and heals at 10.5 s
    d = rig.start(sets=SETTINGS, extra=["--config", str(ROOT / "config" / "quad.yaml"),
                                        "--inject", "wire_break:2@9..10.5"], record=False)
    lines: list[dict[str, Any]] = []
    stop = threading.Event()

    def listen() -> None:
        with d.client() as sub:
            for msg in sub.subscribe(idle_timeout_s=5.0):
                lines.append(msg["data"])
                if stop.is_set():
                    return

    listener = threading.Thread(target=listen, daemon=True)
    listener.start()
    with d.client() as c:
        c.request("arm", {"channel": "all"})
        d.wait_for(lambda s: _states(s) == ["MAINTAIN"] * 4, 15.0, "every channel in MAINTAIN")
        st = d.wait_for(lambda s: s["channels"][1]["state"] == "FAULT", 15.0, "channel 2's wire break")
        ch = st["channels"]
        assert ch[1]["fault"].startswith("wire_break")
        assert ch[0]["state"] == "FAULT" and ch[0]["fault"].startswith("group_fault: channel 2")
        assert ch[0]["fault_detail"]["values"]["channel"] == 2
        assert [x["state"] for x in ch[2:]] == ["MAINTAIN", "MAINTAIN"]   # the other group keeps going
        assert not st["board_failsafe"]                        # so the board's one fail-safe stays off
        time.sleep(0.3)
        stop.set()

        # the same period latched both, and both ran at 0 within 2 periods of it
        first = next(i for i, s in enumerate(lines) if s["channels"][1]["state"] == "FAULT")
        k = lines[first]["period_index"]
        assert lines[first]["channels"][0]["state"] == "FAULT"
        assert lines[first]["channels"][0]["duty"] == 0.0 and lines[first]["channels"][1]["duty"] == 0.0
        after = [s for s in lines if k + 2 <= s["period_index"] <= k + 6]
        assert after and all(s["channels"][c]["duty_applied"] == 0.0 for s in after for c in (0, 1))
        assert all(s["channels"][c]["duty_applied"] > 0.0 for s in after for c in (2, 3))

        # channel 1 alone cannot clear: channel 2 still latches the group
        with pytest.raises(CommandRefused) as exc:
            c.request("fault-clear", {"channel": 1})
        assert "channel 2" in exc.value.message
        d.wait_for(lambda s: s["t_s"] > 10.8, 10.0, "the wire to heal (10.5 s)")
        res = c.request("fault-clear", {"channel": [1, 2]})    # channel 2's probe, then its partner
        assert [x["state"] for x in res["channels"]] == ["IDLE", "IDLE"]
        c.request("arm", {"channel": [1, 2]})                  # re-armed: heats again
        d.wait_for(lambda s: _states(s) == ["MAINTAIN"] * 4, 15.0, "the pair primed again")
    d.assert_loop_kept_time(d.status())
    assert d.shutdown() == 0
    listener.join(timeout=5.0)


def test_an_identification_plan_drives_the_channel_it_is_given(rig, tmp_path: Path, capsys) -> None:
    """`smad identify plan --channel 2` holds channel 2 only and its fit reads /channel2 (and without a
    channel a multi-channel daemon refuses the plan before any trial)."""
    from smad.cli.main import main
    from smad.identify.store import bridge_trials, open_dataset
    from smad.runtime.recorder import read_recording

    d = rig.start(sets=SETTINGS, extra=["--config", str(ROOT / "config" / "two-wires.yaml")], record=False)
    plan = ["identify", "plan", "bridge", "--socket", str(d.sock), "--yes", "--no-progress",
            "--resistors", "4.5,5.5,6.5", "--duration-s", "1", "--duty", "20"]
    assert main([*plan, "--out", str(tmp_path / "none")]) != 0
    assert "this daemon drives 2 channels" in capsys.readouterr().err
    assert d.status()["recording"] is None       # refused before it started a recording
    assert main([*plan, "--out", str(tmp_path / "ch2"), "--channel", "2"]) == 0, capsys.readouterr().err
    data = open_dataset(tmp_path / "ch2", "bridge")
    entry = data.manifest["trials"][0]
    assert entry["channel"] == 2
    held = read_recording(entry["file"], channel=2).periods
    other = read_recording(entry["file"], channel=1).periods
    assert np.count_nonzero(held["duty"] == 0.2) == 25     # one hold of 1 s at 20 % on channel 2
    assert not other["duty"].any()                     # channel 1 stayed at 0 throughout
    assert [len(tr.vd_v) for tr in bridge_trials(data)] == [25 * 38] * 3   # the ON samples of /channel2
    assert d.shutdown() == 0
