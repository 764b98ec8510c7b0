"""The emulated board: PWM + MOSFET + wire plant + environment + analogue chain + ADC + encoder.

Everything a real board and its wire would do, producing the same raw sample stream. The virtual
backend (in-process) and the mock board process drive EmulatedBoard; campaigns drive
EmulatedBoards, several independent boards in lockstep (rows of one numpy batch). A row's
behaviour depends only on its own scenario and seed, never on the other rows.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from smad.chain.faults import ActiveFaults
from smad.chain.frontend import FrontEndBatch
from smad.chain.kernel import stamp
from smad.chain.pwm import _GOLDEN, PwmDrivers
from smad.config import as_config
from smad.emulation import kernel as fused
from smad.emulation.scenario import Scenario
from smad.plant.environment import Ambient, AmbientRows, ConvectionNoiseRows, Load, nominal_stress_to_mass_kg
from smad.plant.material import GRAVITY_M_S2, WireModel
from smad.plant.pair import PairBatch
from smad.plant.wire import WireBatch, WireTruth, WireTruthRows
from smad.protocol.samples import SAMPLE_DTYPE


@dataclass(frozen=True, slots=True)
class PeriodTruth:
    wire: WireTruth
    tamb_c: float
    ticks_on: int
    faults: frozenset[str]


@dataclass(frozen=True, slots=True)
class PeriodTruthRows:
    wire: WireTruthRows
    tamb_c: np.ndarray
    ticks_on: np.ndarray
    faults: list[frozenset[str]]

    def row(self, i: int) -> PeriodTruth:
        return PeriodTruth(self.wire.row(i), float(self.tamb_c[i]), int(self.ticks_on[i]), self.faults[i])

    @staticmethod
    def of(wire: WireTruthRows, tamb_c: np.ndarray, ticks_on: np.ndarray, faults: list[frozenset[str]]
           ) -> PeriodTruthRows:
        """PeriodTruthRows(...) without the frozen dataclass's field-by-field __init__ (as
        WireTruthRows.of; one per period of every campaign batch)."""
        t = _PeriodTruthSlots()
        t.wire, t.tamb_c, t.ticks_on, t.faults = wire, tamb_c, ticks_on, faults
        t.__class__ = PeriodTruthRows
        return t  # type: ignore[return-value]


class _PeriodTruthSlots:
    __slots__ = PeriodTruthRows.__slots__


assert PeriodTruthRows.__basicsize__ == _PeriodTruthSlots.__basicsize__


class EmulatedBoards:
    def __init__(self, cfg: Mapping[str, Any], scenarios: Sequence[Scenario], seeds: Sequence[int],
                 pair_plants: Sequence[Mapping[str, Any]] | None = None) -> None:
        """pair_plants (mechanics.coupling: pair): rows 2i and 2i + 1 are the two wires of pair i,
        row r's wire built from pair_plants[r] (smad/plant/pair.py)."""
        cfg = as_config(cfg)
        if len(scenarios) != len(seeds) or not scenarios:
            raise ValueError("EmulatedBoards needs one seed per scenario, at least one")
        rates = cfg.rates
        self.rows = len(scenarios)
        self.samples_per_period = cfg.timing.samples_per_period
        self.period_s = 1.0 / rates.pwm_hz
        self.dt_s = 1.0 / rates.sample_hz
        plant_cfg = cfg.plant
        wire = WireModel.from_config(plant_cfg)
        # Scenarios name stresses as the thesis does; the load is a mass, so a thicker or
        # thinner true wire sees a different stress from the same weights.
        to_true = wire.stress_mpa(nominal_stress_to_mass_kg(1.0))
        noise = plant_cfg.convection_noise
        self.ambients: list[Ambient] = []
        self.loads: list[Load] = []
        self.faults: list[ActiveFaults] = []
        chain_rngs, env_rngs, pwm_starts = [], [], []
        for scenario, seed in zip(scenarios, seeds, strict=True):
            env_ss, chain_ss, pwm_ss = np.random.SeedSequence(seed).spawn(3)
            self.ambients.append(Ambient(
                cfg.environment, scenario.tamb_c, scenario.chamber_phase, scenario.door_openings,
                scenario.ambient_ramps,
            ))
            self.loads.append(Load(
                scenario.stress_mpa * to_true, [(t, s * to_true) for t, s in scenario.stress_changes],
                plant_cfg.load.change_duration_s,
            ))
            env_rngs.append(np.random.default_rng(env_ss))
            pwm_starts.append(float(np.random.default_rng(pwm_ss).random()))
            self.faults.append(ActiveFaults(scenario.faults))
            chain_rngs.append(np.random.default_rng(chain_ss))
        # Per-row state as arrays, so a period costs no Python call per row (one board: the
        # daemon's virtual board, whose chamber setpoint is a live parameter, keeps Ambient's own).
        self.ambient_rows = AmbientRows(self.ambients, vectorize=self.rows > 1)
        self.convection = ConvectionNoiseRows(noise["relative_std"], noise["correlation_time_s"], env_rngs)
        self.pwm = PwmDrivers(self.samples_per_period, rates["dither"], np.array(pwm_starts))
        self._stress_steady = np.array([ld.stress_mpa(0.0) for ld in self.loads])
        self._stress_changing = [i for i, ld in enumerate(self.loads) if ld.changes]
        # a pair's stresses come from its mechanics: a load change (condition C) is a change of the mass on
        # wire A's side, i.e. of the joint's external load, by the same force (N per true MPa of the change)
        self._pair_newton_per_mpa = nominal_stress_to_mass_kg(1.0) * GRAVITY_M_S2 / to_true
        self._no_faults = [frozenset()] * self.rows
        t_init = plant_cfg["initial_temp_c"]
        temps = np.array([a.temp_c if math.isnan(t_init) else t_init for a in self.ambients])
        if cfg.mechanics.coupling == "pair" and pair_plants is None:
            raise ValueError("mechanics.coupling: pair couples channels 2i+1 and 2i+2 of a board: it needs a config "
                             "with an even number of channels (config/pair.yaml)")
        self.plant: WireBatch | PairBatch = (
            PairBatch(pair_plants, cfg.mechanics, temps, self.dt_s) if pair_plants is not None
            else WireBatch(plant_cfg, temps, np.array([ld.stress_mpa(0.0) for ld in self.loads])))
        self.front = FrontEndBatch(
            cfg.chain, cfg.environment, self.samples_per_period, rates.sample_hz, chain_rngs
        )
        self._supply_emf = np.full(self.rows, self.front.supply_v)
        self.period_index = 0
        self.length0_m = self.plant.length_m(self.plant.xi_m, self.plant.stress_mpa)
        self._t_us_step = round(self.dt_s * 1e6)
        self.any_faults = any(s.faults for s in scenarios)
        self.supply_steps = [s.supply_steps for s in scenarios]
        self.any_supply_steps = any(self.supply_steps)
        self._fused = self._fused_setup(cfg)

    def _fused_setup(self, cfg: Any) -> str | None:
        """Which fused period kernel serves these boards (smad/emulation/kernel.py), or None: supply
        steps, the thermocouple staircase and the pair mechanics take the step-by-step path, and so
        does every period while any fault is scheduled (run_period checks: faults can be injected live)."""
        plant, front = self.plant, self.front
        if not isinstance(plant, WireBatch) or self.any_supply_steps or front.staircase_c > 0.0:
            return None
        conv = self.convection
        a = math.exp(-self.period_s / conv.tau_s) if conv.std > 0.0 else 0.0
        self._fused_floats = np.array([
            _GOLDEN, front.ripple_w, front.ripple_v, a, conv.std * math.sqrt(1.0 - a * a) if conv.std > 0.0 else 0.0,
            front.series_ohm(), self.dt_s,
        ])
        self._fused_ints = np.array([
            self.pwm.ticks, int(self.pwm.dither), int(conv.std > 0.0), front.adc.full_scale, self._t_us_step, 1,
        ], dtype=np.int64)
        amb = self.ambient_rows
        self._chamber = (amb._setpoint, amb._band, amb._cycle, amb._phase, amb._static, amb._static_c, amb.vector_rows)
        self._board_chambers: list[tuple[Ambient, int, int]] | None = None   # share_chambers
        self._conducting = np.ones(self.rows, dtype=np.bool_)
        self._fused_scratch = (np.empty(self.rows), np.empty(self.rows), np.empty(self.rows))
        if plant.segments > 1:
            return "segments"
        return "play" if plant.hysteresis == "play" else "loops"

    def share_chambers(self, ambients: Sequence[Ambient], channels: int, vectorize: bool) -> bool:
        """Rows b*C .. b*C + C-1 are the channels of board b, which share ambients[b] (its chamber) and
        channel 0's thermocouple reading (smad.emulation.channels): the fused period then computes
        both itself, one dispatch for the whole board. A board's chamber is advanced once a period
        (a door's rate limit is state), its value copied to its channels. False (nothing changed)
        where the fused period does not serve these rows; run_period with tamb_c stays valid either way."""
        if self._fused is None or len(ambients) * channels != self.rows:
            return False
        per_row = AmbientRows([ambients[r // channels] for r in range(self.rows)], vectorize=vectorize)
        self._chamber = (per_row._setpoint, per_row._band, per_row._cycle, per_row._phase, per_row._static,
                         per_row._static_c, per_row.vector_rows)
        others = sorted({r // channels for r in per_row.other_rows})
        self._board_chambers = [(ambients[b], b * channels, (b + 1) * channels) for b in others]
        self._fused_ints[fused.I_TC_CHANNELS] = channels
        return True

    @property
    def t_s(self) -> float:
        """Start time of the next period."""
        return self.period_index * self.period_s

    def run_period(
        self, duties: Sequence[float], tamb_c: np.ndarray | None = None
    ) -> tuple[np.ndarray, PeriodTruthRows]:
        """Run one PWM period on every row at its reference duty; return (B, n) samples and truth.
        tamb_c: every row's ambient for this period, when the rows' chambers are kept elsewhere (the
        channels of one board share its chamber: smad.emulation.channels)."""
        if self._fused is not None and not self.any_faults:   # a live injection sets any_faults
            return self._run_fused(duties, tamb_c)
        n = self.samples_per_period
        t0 = self.t_s
        mid = t0 + 0.5 * self.period_s
        rows = self.rows
        front = self.front
        faults = [f.update(t0) for f in self.faults] if self.any_faults else self._no_faults
        tamb = self.ambient_rows.advance(t0, self.period_s) if tamb_c is None else tamb_c
        stress = self._stress_steady
        if self._stress_changing:
            stress = stress.copy()
            for i in self._stress_changing:
                stress[i] = self.loads[i].stress_mpa(mid)
            if isinstance(self.plant, PairBatch):
                self.plant.shift_external_load((stress[0::2] - self._stress_steady[0::2]) * self._pair_newton_per_mpa)
        h_factor = self.convection.advance(self.period_s)
        ticks_on = self.pwm.ticks_on(duties)
        emf = np.array([front.supply_emf(f) for f in faults]) if self.any_faults else self._supply_emf
        if self.any_supply_steps:
            emf = emf * np.array([_supply_factor(steps, mid) for steps in self.supply_steps])
        conducting = (
            np.array([not ({"wire_break", "wire_short"} & f) for f in faults]) if self.any_faults else True
        )
        r, wire = self.plant.advance(  # the wire is heated by the rippled supply the bridge measures
            ticks_on, n, self.dt_s, front.heating_emf(t0, ticks_on, emf), front.series_ohm(), tamb, stress,
            h_factor, conducting,
        )
        blocks = np.empty((rows, n), dtype=SAMPLE_DTYPE)
        stamp(blocks["seq"], blocks["t_us"], self.period_index * n, self._t_us_step)
        displacement_mm = (self.length0_m - wire.length_m) * 1000.0
        front.sample(blocks, t0, ticks_on, r, emf, tamb, displacement_mm, faults if self.any_faults else None)
        self.period_index += 1
        return blocks, PeriodTruthRows(wire, tamb, ticks_on, faults)


    def _run_fused(self, duties: Sequence[float] | np.ndarray, tamb_c: np.ndarray | None) -> tuple[
            np.ndarray, PeriodTruthRows]:
        """run_period in one or two compiled calls: the same steps, the same numbers."""
        n = self.samples_per_period
        t0 = self.t_s
        rows = self.rows
        front, plant, conv = self.front, self.plant, self.convection
        if tamb_c is None:
            tamb = np.empty(rows)
            if self._board_chambers is None:
                amb = self.ambient_rows
                for i in amb.other_rows:
                    tamb[i] = amb.ambients[i].advance(t0, self.period_s)
            else:
                for ambient, first, stop in self._board_chambers:
                    tamb[first:stop] = ambient.advance(t0, self.period_s)
            chamber = len(self._chamber[6]) > 0
        else:
            tamb = tamb_c if isinstance(tamb_c, np.ndarray) and tamb_c.dtype == np.float64 else np.asarray(
                tamb_c, dtype=np.float64)
            chamber = False
        stress = self._stress_steady
        if self._stress_changing:
            stress = stress.copy()
            mid = t0 + 0.5 * self.period_s
            for i in self._stress_changing:
                stress[i] = self.loads[i].stress_mpa(mid)
        plant.stress_mpa = stress
        col = conv.next_column() if conv.std > 0.0 else 0
        duty = np.asarray(duties, dtype=np.float64)
        n_on = np.empty(rows, dtype=np.int64)
        h_factor, heat_emf, displacement = self._fused_scratch   # read within this call only
        truth = np.empty((6, rows))   # fresh every period; indexed, not unpacked (iterating makes views slowly)
        t_end, xi_end, strain, length, r_end, power_w = truth[0], truth[1], truth[2], truth[3], truth[4], truth[5]
        blocks = np.empty((rows, n), dtype=SAMPLE_DTYPE)
        fp, ip, emf, on = self._fused_floats, self._fused_ints, self._supply_emf, self._conducting
        noise = front.noise
        offsets = noise.next_offsets()
        first_seq = self.period_index * n
        ch = self._chamber
        inputs = (duty, self.pwm._u, chamber, *ch, conv.x, conv._pool, col, front.t_offsets, emf, fp, ip, tamb,
                  n_on, h_factor, heat_emf)
        chain = (noise.table, offsets, front._no_fault_mode, front._vs_div_rows, front._no_tc_open, tamb,
                 self.length0_m, front._kernel_params, front.transient_weight)
        out = (blocks, displacement)
        temp, arg, power_on_w, heating, r = plant._scratch(rows, n)
        if self._fused == "play":
            used = fused.play_heat(t0, *inputs, plant.temp_c, plant.xi_m, stress, on, plant.lumped_params,
                                   plant._rp, temp, arg, power_on_w, heating, t_end)
            np.tanh(arg[:used], out=arg[:used])  # numpy's own tanh: see smad/plant/kernel.py
            fused.play_finish(t0, first_seq, plant.xi_m, stress, n_on, tamb, temp, arg, power_on_w, heating, t_end,
                              plant.lumped_params, plant._rp, r, xi_end, strain, length, r_end, power_w,
                              emf, front.t_offsets, *chain, ip, *out)
        elif self._fused == "loops":
            fused.loops_period(t0, first_seq, *inputs, plant.temp_c, plant.xi_m, stress, on, plant.lumped_params,
                               plant._rp, *plant.loop_state, r, t_end, xi_end, strain, length, r_end, power_w,
                               *chain, *out)
        else:
            fused.segments_period(
                t0, first_seq, *inputs, plant.segment_temp_c, plant.segment_xi_m, stress, on,
                plant._segment_params, plant._rp, plant.segment_model, *plant.loop_state,
                r, t_end, xi_end, strain, length, r_end, power_w, *chain, *out)
        plant.temp_c = t_end
        plant.xi_m = xi_end
        self.period_index += 1
        wire = WireTruthRows.of(t_end, xi_end, stress, strain, length, r_end, power_w)
        return blocks, PeriodTruthRows.of(wire, tamb, n_on, self._no_faults)


def _supply_factor(steps: Sequence[tuple[float, float, float]], t_s: float) -> float:
    """The supply's EMF relative to nominal at t_s: the product of the sags active then."""
    factor = 1.0
    for t0, t1, f in steps:
        if t0 <= t_s < t1:
            factor *= f
    return factor


_WARM_CONFIGS: set[tuple[str, int, str]] = set()


def warm_kernels(cfg: Mapping[str, Any]) -> None:
    """Load the compiled kernels (numba's on-disk cache: ~0.5-2 s on first use in a process) by
    running one period on a throwaway board, so a board that runs on the wall clock (the virtual
    and mock boards) does not spend its first period loading them."""
    coupling = str(cfg.get("mechanics", {}).get("coupling", "none"))
    key = (str(cfg["plant"].get("hysteresis", "play")), int(cfg["plant"].get("segments", 1)), coupling)
    if key in _WARM_CONFIGS:
        return
    _WARM_CONFIGS.add(key)
    if coupling == "pair":
        EmulatedBoards(cfg, [Scenario(tamb_c=20.0, stress_mpa=189.0)] * 2, [0, 1],
                       pair_plants=[cfg["plant"]] * 2).run_period((0.5, 0.0))
        return
    boards = EmulatedBoards(cfg, [Scenario(tamb_c=20.0, stress_mpa=189.0)], [0])
    boards.run_period((0.5,))
    boards._fused = None   # and the step-by-step path, which a live fault injection switches to
    boards.run_period((0.5,))


class EmulatedBoard:
    """One emulated board: the single-row view of EmulatedBoards."""

    def __init__(self, cfg: Mapping[str, Any], scenario: Scenario, seed: int) -> None:
        warm_kernels(cfg)
        self.boards = EmulatedBoards(cfg, [scenario], [seed])
        self.samples_per_period = self.boards.samples_per_period
        self.period_s = self.boards.period_s
        self.dt_s = self.boards.dt_s

    @property
    def t_s(self) -> float:
        return self.boards.t_s

    @property
    def period_index(self) -> int:
        return self.boards.period_index

    @property
    def ambient(self) -> Ambient:
        return self.boards.ambients[0]

    @property
    def plant(self) -> WireBatch:
        return self.boards.plant

    def run_period(self, duty: float) -> tuple[np.ndarray, PeriodTruth]:
        blocks, truth = self.boards.run_period((duty,))
        return blocks[0], truth.row(0)
