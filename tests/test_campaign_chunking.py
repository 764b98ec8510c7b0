"""A multi-channel campaign's trials do not depend on --jobs or on how they are chunked (issue 14).

A board's channels share its chamber (the first channel's draw) and its thermocouple, so which trials
share a board changes their numbers. The boards are therefore packed once for the whole campaign and a
chunk is always a run of whole boards: every executor and every --jobs level runs the same boards.
"""

from __future__ import annotations

import json
from pathlib import Path

from smad.config import load_config
from smad.experiments.campaign import campaign_chunks
from smad.experiments.conditions import campaign_specs
from smad.experiments.trial import jsonable, run_trial_chunk

ROOT = Path(__file__).resolve().parent.parent
QUAD = load_config([ROOT / "config" / "quad.yaml"])


def _rows(cfg, specs, jobs: int, size: int) -> list[str]:
    out: list[str | None] = [None] * len(specs)
    for chunk in campaign_chunks(specs, jobs, channels=cfg.channel_count, size=size):
        for i, row in zip(chunk, run_trial_chunk(cfg, [specs[i] for i in chunk]), strict=True):
            out[i] = json.dumps(jsonable(row), sort_keys=True)
    assert None not in out
    return out   # type: ignore[return-value]


def test_a_quad_campaign_gives_each_trial_the_same_result_at_any_chunking() -> None:
    # 30 trials, six per chamber setpoint: packed per chunk (as before), --jobs 3 cut the -15 C trials
    # 3-6 onto other boards than --jobs 1 did, and their t_AD changed (2.12 -> 2.08 s, the chamber of
    # another first channel)
    specs = campaign_specs(QUAD, ("A",), ("no-priming",), 2, 0)
    assert len(specs) == 30
    one = _rows(QUAD, specs, jobs=1, size=16)
    assert _rows(QUAD, specs, jobs=3, size=16) == one
    assert _rows(QUAD, specs, jobs=2, size=4) == one
