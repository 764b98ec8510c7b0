"""The cycle's motion-while-primed windows under condition C: those the load change falls in are counted apart."""

from __future__ import annotations

import math

from smad.experiments.cycle import SETTLE_S, UNINTENDED_LIMIT_PCT, CycleSpec, run_cycles, summary, toggle_metrics


def test_windows_overlapping_the_load_change_are_flagged_and_kept_out_of_the_goal_count() -> None:
    # tuning seed 102: the load changes at 41.1 s, inside the window of the toggle at 37 s, both wires primed
    run = run_cycles([CycleSpec(condition="C", seed=102, every_s=5.0, minute_s=40.0)])[0]
    assert math.isfinite(run.load_change_s) and run.load_change_end_s > run.load_change_s
    rows = toggle_metrics(run)
    kept = [r for r in rows[1:] if math.isfinite(r.unintended_primed_pct)]
    assert kept
    for n, r in enumerate(rows):
        if not math.isfinite(r.unintended_primed_pct):
            assert not r.load_change
            continue
        t_next = rows[n + 1].t_request_s if n + 1 < len(rows) else math.inf
        # the window runs from when both wires are primed (after the request) to the next request
        overlaps = r.t_request_s <= run.load_change_end_s + SETTLE_S and t_next >= run.load_change_s
        assert r.load_change <= overlaps            # flagged only where the change can fall in the window
        assert 0.0 <= r.wire_xi_change_pct <= 100.0
    flagged = [r for r in kept if r.load_change]
    assert [r.t_request_s for r in flagged] == [37.0]
    # the joint moves with the load: the window is over the limit, which is why it is counted apart
    assert flagged[0].unintended_primed_pct > UNINTENDED_LIMIT_PCT > 0.0
    s = summary(run)
    plain = [r for r in kept if not r.load_change]
    assert s["primed_windows"] == len(plain)
    assert s["load_change_windows"] == len(kept) - len(plain)
    assert s["primed_over_limit_no_load_change"] == sum(r.unintended_primed_pct > UNINTENDED_LIMIT_PCT for r in plain)
