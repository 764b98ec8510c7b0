"""The analogue front end of Appendix A, one PWM period of 5 kHz samples per call, for a batch of
independent boards (rows) at once.

Per sample, all vectorised: supply EMF with ripple and droop through the source resistance, the
bridge (A.1), the V_d differential amplifier x220 with single-supply clipping at 0 and the 12 V rail
followed by the 0.793 divider, the V_s/2 buffer, the thermocouple conditioner (A.3), the MOSFET
turn-on transient on the first ON samples, sensor noise, the ADC. The encoder is read once a period.
Each row draws its noise from its own generator, so a trial's samples do not depend on which
other trials share its batch.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from smad.chain import kernel
from smad.chain.adc import Adc
from smad.chain.bridge import known_leg_ratio
from smad.chain.faults import OPEN_WIRE_OHM, SAG_FRACTION, SHORT_RESIDUAL_OHM
from smad.config import ChainConfig, EnvironmentConfig

# periods of noise offsets each row draws at a time: a draw's fixed cost (~15 us a generator) is
# most of its cost, and the offsets are the same numbers however they are chunked (the generator's
# stream does not depend on the sizes it is asked for)
_NOISE_PERIODS = 4096
_THERMOCOUPLE_OPEN_V = 11.0  # up-scale burnout drive, beyond the ADC's range
_NO_FAULTS: frozenset[str] = frozenset()


_TABLE_SIZE = 1 << 20
_TABLE: np.ndarray | None = None


def _noise_table() -> np.ndarray:
    """A fixed table of standard normals shared by every board in the process (8 MB, built once)."""
    global _TABLE
    if _TABLE is None:
        _TABLE = np.random.default_rng(0x5A1D).standard_normal(_TABLE_SIZE)
    return _TABLE


_SCALED: dict[tuple[float, ...], np.ndarray] = {}


def _scaled_table(scale: tuple[float, float, float]) -> np.ndarray:
    """The shared table as (sample, channel) rows times the channels' noise levels, built once."""
    table = _SCALED.get(scale)
    if table is None:
        base = _noise_table()
        table = _SCALED[scale] = base[: (len(base) // 3) * 3].reshape(-1, 3) * np.array(scale)
    return table


class _NoiseOffsets:
    """Per-sample noise of a batch of boards: (V_s at the ADC, V_d at the amp input, thermocouple).

    Drawing 600 normals a period costs more than all the physics, so each period reads a window
    of a shared table at an offset each board's own generator draws: white to the processor, and
    still a function of the board's seed alone. Every row draws _NOISE_PERIODS offsets at a
    time, all rows in the same period.
    """

    def __init__(self, rngs: Sequence[np.random.Generator], scale: np.ndarray, n: int) -> None:
        self.table = _scaled_table(tuple(float(x) for x in scale.ravel()))
        self.n = n
        self.rngs = list(rngs)
        self.offsets = np.empty((0, len(self.rngs)), dtype=np.int64)
        self.i = 0

    def next_offsets(self) -> np.ndarray:
        """Where in the table each row's (n, 3) window of this period starts."""
        if self.i >= len(self.offsets):
            high = len(self.table) - self.n
            self.offsets = np.stack(
                [rng.integers(0, high, size=_NOISE_PERIODS) for rng in self.rngs], axis=1
            ) if self.rngs else np.empty((_NOISE_PERIODS, 0), dtype=np.int64)
            self.i = 0
        off = self.offsets[self.i]
        self.i += 1
        return off


class FrontEndBatch:
    def __init__(self, chain: ChainConfig, env: EnvironmentConfig, n_samples: int,
                 sample_hz: float, rngs: Sequence[np.random.Generator]) -> None:
        self.n = n_samples
        self.rows = len(rngs)
        self.dt_s = 1.0 / sample_hz
        bridge = chain.bridge
        self.r_o = bridge.r_o_ohm
        self.b = known_leg_ratio(bridge.r_sm_ohm, bridge.r_om_ohm)
        self.supply_v = chain.supply_v
        self.source_ohm = chain.supply_source_ohm
        self.ripple_v = chain.supply_ripple_v
        self.ripple_w = 2.0 * math.pi * chain.supply_ripple_hz
        self.vd_gain = chain.vd_amp_gain
        self.vd_div = chain.vd_divider_ratio
        self.vd_rail = chain.vd_rail_v
        self.vs_div = chain.vs_divider_ratio
        tc = chain.thermocouple
        self.tc_offset = tc.offset_c
        self.tc_c_per_v = tc.c_per_v
        self.counts_per_mm = chain.encoder_counts_per_mm
        mos = chain.mosfet
        k = min(mos.transient_samples, n_samples)
        # The transient decays over the corrupted samples and is gone after them (Fig. A.14).
        self.transient_weight = np.array([0.35**j for j in range(k)])
        self.vs_sag = mos.transient_vs_sag
        self.vd_kick = mos.transient_vd_kick_v
        self.staircase_c = env.thermocouple_staircase_c
        self.adc = Adc(chain.adc)
        scale = np.array([chain.vs_noise_v, chain.vd_noise_v, tc.noise_c / tc.c_per_v])[:, None]
        self.noise = _NoiseOffsets(rngs, scale, n_samples)
        self.ticks = np.arange(n_samples)
        self.t_offsets = self.ticks * self.dt_s
        self._tc_held = np.full(self.rows, np.nan)
        self._no_fault_mode = np.zeros(self.rows, dtype=np.int64)
        self._vs_div_rows = np.full(self.rows, float(self.vs_div))
        self._no_tc_open = np.zeros(self.rows, dtype=np.bool_)
        self._kernel_params = np.array([
            self.ripple_v, self.r_o, self.source_ohm, self.b, self.vs_sag, self.vd_kick, self.vd_gain,
            self.vd_rail, self.vd_div, _THERMOCOUPLE_OPEN_V, self.adc.gain_error * self.adc.codes_per_v,
            OPEN_WIRE_OHM, SHORT_RESIDUAL_OHM, self.ripple_w, self.tc_offset, self.tc_c_per_v, self.counts_per_mm,
        ], dtype=np.float64)

    def series_ohm(self) -> float:
        """Resistance in series with the wire in the heating path: supply source + sense resistor."""
        return self.source_ohm + self.r_o

    def supply_emf(self, faults: frozenset[str]) -> float:
        if "supply_loss" in faults:
            return 0.0
        return self.supply_v * (SAG_FRACTION if "supply_sag" in faults else 1.0)

    def heating_emf(self, t0_s: float, n_on: np.ndarray, emf_v: np.ndarray) -> np.ndarray:
        """The steady EMF that heats the wire as the rippled supply does over each row's ON window:
        the rms of emf + ripple·sin(ωt) over its ON samples (the wire's I²R follows the square).
        Rows with no ON sample keep emf."""
        # mean of (emf + r)^2 over the first n_on samples = emf^2 + 2 emf <r> + <r^2> (compiled)
        emf = np.asarray(emf_v, dtype=np.float64)
        out = np.empty(len(emf))
        kernel.heating_emf_rows(t0_s, self.t_offsets, self.ripple_w, self.ripple_v,
                                np.asarray(n_on, dtype=np.int64), emf, out)
        return out

    def thermocouple_reading_c(self, tamb_c: np.ndarray) -> np.ndarray:
        """What the conditioner outputs for the true T_amb: optionally the 7.2 staircase."""
        if self.staircase_c <= 0.0:
            return tamb_c
        held = self._tc_held
        jump = ~(np.abs(tamb_c - held) < self.staircase_c)  # also true for the first (NaN) reading
        held[jump] = tamb_c[jump]
        return held.copy()

    def sample(
        self,
        blocks: np.ndarray,
        t0_s: float,
        n_on: np.ndarray,
        r_ohm: np.ndarray,
        emf_v: np.ndarray,
        tamb_c: np.ndarray,
        displacement_mm: np.ndarray,
        faults: Sequence[frozenset[str]] | None = None,
    ) -> None:
        """Fill blocks' (B, n) gate/code/encoder fields for one period (seq and t_us are the board's).

        r_ohm is the wire's resistance at each sample (B, n); only ON samples reach the bridge.
        """
        offsets = self.noise.next_offsets()
        if faults is not None and any(faults):
            r_mode = np.array([kernel.R_OPEN if "wire_break" in f else kernel.R_SHORT if "wire_short" in f
                               else kernel.R_NORMAL for f in faults], dtype=np.int64)
            vs_div = np.array([1.0 if "adc_saturation" in f else self.vs_div for f in faults])
            tc_open = np.array(["thermocouple_open" in f for f in faults])
        else:
            r_mode, vs_div, tc_open = self._no_fault_mode, self._vs_div_rows, self._no_tc_open
        kernel.sample_period(
            np.asarray(n_on, dtype=np.int64), r_ohm, np.asarray(emf_v, dtype=np.float64), t0_s, self.t_offsets,
            self.noise.table, offsets, r_mode, vs_div, tc_open, self.thermocouple_reading_c(tamb_c),
            np.asarray(displacement_mm, dtype=np.float64), self._kernel_params, self.transient_weight,
            self.adc.full_scale, blocks, 0, -1,
        )


class FrontEnd:
    """One board's front end: the single-row view of FrontEndBatch."""

    def __init__(self, chain: ChainConfig, env: EnvironmentConfig, n_samples: int,
                 sample_hz: float, rng: np.random.Generator) -> None:
        self.batch = FrontEndBatch(chain, env, n_samples, sample_hz, [rng])
        self.n = n_samples

    def series_ohm(self) -> float:
        return self.batch.series_ohm()

    def supply_emf(self, faults: frozenset[str]) -> float:
        return self.batch.supply_emf(faults)

    def sample(
        self, block: np.ndarray, t0_s: float, n_on: int, r_on_ohm: np.ndarray, tamb_c: float,
        displacement_mm: float, faults: frozenset[str],
    ) -> None:
        """Fill one block for one period; r_on_ohm is the wire's R at the n_on ON samples."""
        r = np.full((1, self.n), 1.0)
        r[0, :n_on] = r_on_ohm
        self.batch.sample(
            block.reshape(1, -1), t0_s, np.array([n_on]), r, np.array([self.supply_emf(faults)]),
            np.array([tamb_c]), np.array([displacement_mm]), [faults],
        )
