"""plant.hysteresis: madill-wang (docs/plant-hysteresis.md): minor loops on both branches,
return-point memory, the major loop of the play model, and the plant driven through it."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest

from smad.cli.main import main
from smad.config import with_overrides
from smad.plant import hysteresis
from smad.plant.loops import hysteresis_curves
from smad.plant.wire import WirePlant

A, C, SHIFT = 0.07268, 101.77, 30.0


def _trace(u: np.ndarray, heating: bool = True) -> np.ndarray:
    state = hysteresis.initial_state(1, u[:1], heating=heating)
    out = np.empty_like(u)
    hysteresis.trace(u, *state, A, C, SHIFT, out)
    return out


def _path(*points: float) -> np.ndarray:
    return np.concatenate([np.linspace(a, b, 400)[1:] for a, b in itertools.pairwise(points)])


def test_major_loop_is_the_two_logistic_branches():
    up, down = np.linspace(-40.0, 200.0, 500), np.linspace(200.0, -40.0, 500)
    xi = _trace(np.concatenate([up, down]))
    heat = 1.0 / (1.0 + np.exp(A * (up - C)))
    cool = 1.0 / (1.0 + np.exp(A * (down - C + SHIFT)))
    assert np.allclose(xi[:500], heat, atol=1e-12)
    # the cooling half starts from the reversal at 200 (xi 8e-4, not 0): within that of the branch
    assert np.allclose(xi[500:], cool, atol=1e-3)


def test_minor_loops_move_xi_on_both_branches_and_close_on_their_start():
    # heating branch: reverse at 100, cool to 60, heat back past 100
    u = _path(-40.0, 100.0, 60.0, 100.0, 130.0)
    xi = _trace(u)
    i_rev = 398  # the end of the first ramp: 100
    at_60 = i_rev + 399
    assert xi[at_60] > xi[i_rev] + 0.05           # gradual A->M inside the loop: not frozen
    back = i_rev + 2 * 399
    assert xi[back] == pytest.approx(xi[i_rev], abs=1e-12)   # return-point memory
    # and then it carries on along the major heating branch
    assert xi[-1] == pytest.approx(1.0 / (1.0 + np.exp(A * (130.0 - C))), abs=1e-12)
    # cooling branch from the hot end: reverse at 80, heat to 110, cool back past 80
    u = _path(200.0, 80.0, 110.0, 80.0, 40.0)
    xi = _trace(u, heating=False)
    i_rev = 398
    assert xi[i_rev + 399] < xi[i_rev] - 0.05      # gradual M->A inside the loop
    assert xi[i_rev + 2 * 399] == pytest.approx(xi[i_rev], abs=1e-12)


def test_nested_loops_wipe_out_in_order():
    u = _path(-40.0, 110.0, 60.0, 95.0, 75.0, 95.0, 110.0, 150.0)
    xi = _trace(u)
    first_95 = 3 * 399 - 1
    assert xi[5 * 399 - 1] == pytest.approx(xi[first_95], abs=1e-12)     # inner loop closes at 95
    assert xi[6 * 399 - 1] == pytest.approx(xi[399 - 1], abs=1e-12)      # outer one at 110


def test_stress_shifts_both_branches_by_their_clausius_clapeyron_slopes(cfg):
    plant = with_overrides(cfg, {"plant.hysteresis": "madill-wang", "plant.phase.cooling_b_c_per_mpa": 0.25})["plant"]
    lo, hi = (hysteresis_curves(plant, s)["paths"]["major"] for s in (101.0, 277.0))

    def mid(p: dict, heating: bool) -> float:
        t, xi = np.array(p["temp_c"]), np.array(p["xi_m"])
        half = len(t) // 2
        t, xi = (t[:half], xi[:half]) if heating else (t[half:], xi[half:])
        return float(t[np.argmin(np.abs(xi - 0.5))])

    assert mid(hi, True) - mid(lo, True) == pytest.approx(0.1932 * 176.0, abs=1.0)
    assert mid(hi, False) - mid(lo, False) == pytest.approx(0.25 * 176.0, abs=1.0)


def test_plant_primed_by_pwm_moves_xi_inside_the_loop(cfg):
    """Held near the peak by a duty that switches, the play plant's xi stays put on cooling; the
    madill-wang plant's goes up and down: the primed strain variation of the thesis's 7.5.2."""
    spans = {}
    for model in ("play", "madill-wang"):
        plant = WirePlant(with_overrides(cfg, {"plant.hysteresis": model})["plant"], 20.0, 189.0)
        xis = []
        for k in range(1500):
            n_on = 200 if k < 40 else (26 if (k // 25) % 2 else 20)   # preheat, then 1 s up / 1 s down
            plant.advance(n_on, 200, 2e-4, 10.5, 0.1166, 20.0, 189.0, 1.0)
            if k >= 750:
                xis.append(plant.xi_m)
        spans[model] = max(xis) - min(xis)
    # 89.5...95.7 C, inside the major loop: play only creeps up its heating branch
    assert spans["play"] < 1e-5
    assert spans["madill-wang"] > 0.008


def test_sim_hysteresis_cli_prints_loops_and_draws_them(tmp_path, capsys):
    png = tmp_path / "loops.png"
    rc = main(["sim", "hysteresis", "--stress-mpa", "101", "--json", "--plot", str(png),
               "--set", "plant.hysteresis=madill-wang", "--compare-play"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and png.stat().st_size > 10_000
    assert out["model"] == "madill-wang" and set(out["paths"]) == {"major", "minor_heating", "minor_cooling"}
    p = out["paths"]["minor_heating"]
    assert len(p["temp_c"]) == len(p["xi_m"]) == len(p["resistance_ohm"]) == len(p["strain_pct"])
    with pytest.raises(SystemExit) as bad:
        main(["sim", "hysteresis", "--stress-mpa", "-5"])
    assert bad.value.code == 2


def test_quiet_is_exactly_the_moves_that_leave_the_stack_alone():
    # the kernels skip _move when quiet() says a move neither reverses nor wipes out: on a random
    # walk through nested loops that must be exactly the moves after which depth and stack stand
    rng = np.random.default_rng(7)
    u_path = C + np.cumsum(rng.normal(0.0, 3.0, 4000)) % 120.0 - 60.0
    stack_u, stack_xi, depth, extreme = hysteresis.initial_state(1, u_path[:1])
    kinds = set()
    for u in u_path[1:]:
        d = int(depth[0])
        q = hysteresis.quiet(u, d, stack_u[0, d - 1], stack_u[0, d - 2], extreme[0])
        before = stack_u.copy(), stack_xi.copy()
        hysteresis._move(0, u, stack_u, stack_xi, depth, extreme, A, C, SHIFT)
        assert extreme[0] == u
        if q:
            assert depth[0] == d and np.array_equal(stack_u, before[0]) and np.array_equal(stack_xi, before[1])
        else:
            assert depth[0] != d
        kinds.add((q, int(depth[0]) - d))
    assert {(True, 0), (False, 1), (False, -2)} <= kinds   # quiet moves, reversals and wipe-outs all met
