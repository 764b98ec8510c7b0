"""The data processor (A.2.2): windows of 5 kHz samples -> 25 Hz PeriodRecords.

R_sma is computed per ON sample and averaged, dropping the first `drop_on_samples` samples of every
ON run (the MOSFET/op-amp transient of Fig. A.14): a sample counts when it and the `drop` samples
before it are all ON, which holds for any gate pattern. T_amb is averaged over all samples of the
window (the thermocouple does not depend on the gate), the encoder is read at the window's end.
`reduce` works on a batch of equal-length windows (rows) at once; `process` is one window.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit

from smad.chain.bridge import known_leg_ratio
from smad.config import as_config
from smad.processing import kernel
from smad.processing.record import PeriodRecord
from smad.processing.resistance import resistance_function
from smad.protocol.samples import SAMPLE_DTYPE

_MIN_SUPPLY_V = 0.5  # below this V_s the bridge ratio is meaningless
# A partial ON window is a measurement when at least this fraction of its usable samples arrived
ENOUGH_NUM, ENOUGH_DEN = 1, 2
FIT_MIN_SAMPLES = 6  # fewer arrived: a run that short barely moves in R, and their plain mean is kept


@dataclass(frozen=True, slots=True)
class ReducedRows:
    supply_v: np.ndarray
    resistance_ohm: np.ndarray
    tamb_c: np.ndarray
    displacement_mm: np.ndarray
    samples_used: np.ndarray
    duty_applied: np.ndarray
    adc_saturated: np.ndarray
    _columns: list[tuple[Any, ...]] | None = None

    def columns(self) -> list[tuple[Any, ...]]:
        """Per row (supply_v, resistance_ohm, tamb_c, displacement_mm, samples_used, duty_applied,
        adc_saturated) as Python numbers, converted once for all rows."""
        if self._columns is None:
            cols = list(zip(
                self.supply_v.tolist(), self.resistance_ohm.tolist(), self.tamb_c.tolist(),
                self.displacement_mm.tolist(), self.samples_used.tolist(), self.duty_applied.tolist(),
                self.adc_saturated.tolist(), strict=True,
            ))
            object.__setattr__(self, "_columns", cols)
            return cols
        return self._columns


class _ReducedSlots:
    __slots__ = ReducedRows.__slots__


assert _ReducedSlots.__slots__ == tuple(f.name for f in dataclasses.fields(ReducedRows))
assert ReducedRows.__basicsize__ == _ReducedSlots.__basicsize__


class _RecordSlots:
    """PeriodRecord's slots on a plain class, to build records fast (`_new_record`)."""

    __slots__ = PeriodRecord.__slots__


# CPython allows the __class__ assignment in _new_record only between classes of one slot layout
assert _RecordSlots.__slots__ == tuple(f.name for f in dataclasses.fields(PeriodRecord))
assert (PeriodRecord.__basicsize__, PeriodRecord.__dictoffset__, PeriodRecord.__weakrefoffset__) == (
    _RecordSlots.__basicsize__, 0, 0)


def _new_record(k: int, t_s: float, supply_v: float, resistance_ohm: float, tamb_c: float,
                displacement_mm: float, used: int, total: int, duty: float, saturated: int, lost: int = 0,
                on_lost: int = 0) -> PeriodRecord:
    """PeriodRecord(k, t_s, ...), the same object, in a third of the time: a frozen dataclass's
    __init__ goes through object.__setattr__ field by field, and a campaign makes one record per
    trial per period. The slots are written on a plain class with PeriodRecord's layout, which
    the finished instance then becomes (it is frozen from there on, as any PeriodRecord)."""
    rec = _RecordSlots()
    rec.period_index = k
    rec.t_s = t_s
    rec.supply_v = supply_v
    rec.resistance_ohm = resistance_ohm
    rec.tamb_c = tamb_c
    rec.displacement_mm = displacement_mm
    rec.samples_used = used
    rec.samples_total = total
    rec.duty_applied = duty
    rec.adc_saturated = saturated
    rec.samples_lost = lost
    rec.on_samples_lost = on_lost
    rec.__class__ = PeriodRecord
    return rec  # type: ignore[return-value]


class DataProcessor:
    def __init__(self, cfg: Mapping[str, Any]) -> None:
        cfg = as_config(cfg)   # a recording's plain copy is validated the same way
        proc, chain = cfg.processing, cfg.chain
        adc = chain.adc
        volts_per_code = adc.range_v / (2 ** (adc.bits - 1) - 1) / proc.adc_gain_correction
        self.full_scale = 2 ** (adc.bits - 1) - 1
        self.vd_per_code = volts_per_code / proc.vd_gain
        self.vs_per_code = volts_per_code / proc.vs_gain
        tc = chain.thermocouple
        self.tamb_c_per_code = volts_per_code * tc.c_per_v
        self.tamb_offset_c = tc.offset_c
        self.mm_per_count = 1.0 / chain.encoder_counts_per_mm
        self.drop = proc.drop_on_samples
        self.samples_per_period = cfg.timing.samples_per_period
        self.resistance = resistance_function(proc)
        bridge = proc["bridge"]
        self._method = kernel.METHOD_POLYNOMIAL if proc["resistance_method"] == "polynomial" else kernel.METHOD_BRIDGE
        self._coefficients = np.array(
            [bridge["r_o_ohm"], known_leg_ratio(bridge["r_sm_ohm"], bridge["r_om_ohm"]), *proc["polynomial"]],
            dtype=np.float64,
        )
        # load the compiled reduction now (numba's on-disk cache, ~0.3 s on first use in a process),
        # not inside the first control period: for whole blocks and for the control windows cut from them
        # (C-contiguous, strided and Fortran-ordered arrays are three compiled versions to numba; a
        # multi-channel board's (C, n) window is Fortran-ordered, and two rows, because numpy calls a
        # one-row slice contiguous: either would otherwise load in a daemon's first period)
        whole = np.zeros((2, self.samples_per_period + 1), dtype=SAMPLE_DTYPE)
        self.reduce(whole)
        self.reduce(whole[:, :-1])
        self.reduce(np.asfortranarray(whole))
        warm = np.zeros(12, dtype=SAMPLE_DTYPE)
        warm["seq"], warm["gate"], warm["vs_code"] = np.arange(12), 1, 1000
        self._partial(warm[np.arange(12) != 8], 0, 0.0, 0, 12, 0.5)   # and the one for windows with holes

    def usable(self, gate: np.ndarray) -> np.ndarray:
        """(B, n) bool: ON samples that are not among the first `drop` of their ON run."""
        g = gate.astype(bool)
        keep = g.copy()
        for d in range(1, self.drop + 1):
            keep[:, d:] &= g[:, :-d]
            keep[:, :d] = False
        return keep

    def reduce(self, windows: np.ndarray) -> ReducedRows:
        """Process a (B, n) array of SAMPLE_DTYPE windows."""
        if not windows.flags.writeable:
            # a read-only window (decoded from a link's bytes) is another array type to numba: one
            # more compile, inside a control period; a copy of one window costs a microsecond
            windows = windows.copy()
        rows = windows.shape[0]
        out = _ReducedSlots()   # ReducedRows(...), as _new_record builds a PeriodRecord
        f, n = np.empty((5, rows)), np.empty((2, rows), dtype=np.int64)   # rows of two arrays: fewer allocations
        out.supply_v, out.resistance_ohm, out.tamb_c, out.displacement_mm = f[0], f[1], f[2], f[3]
        out.duty_applied = f[4]
        out.samples_used, out.adc_saturated, out._columns = n[0], n[1], None
        out.__class__ = ReducedRows
        kernel.reduce_blocks(
            windows, self.drop, self.vd_per_code, self.vs_per_code, self._method, self._coefficients, _MIN_SUPPLY_V,
            self.full_scale, self.tamb_c_per_code, self.tamb_offset_c, self.mm_per_count,
            self.samples_per_period, out.supply_v, out.resistance_ohm, out.tamb_c, out.displacement_mm,
            out.samples_used, out.duty_applied, out.adc_saturated,
        )
        return out

    @staticmethod
    def record(rows: ReducedRows, i: int, period_index: int, t_s: float, samples_total: int) -> PeriodRecord:
        """Row i's record: _new_record written out, as this runs once per trial per period."""
        cols = rows._columns
        if cols is None:
            cols = rows.columns()
        rec = _RecordSlots()
        rec.period_index = period_index
        rec.t_s = t_s
        (rec.supply_v, rec.resistance_ohm, rec.tamb_c, rec.displacement_mm, rec.samples_used, rec.duty_applied,
         rec.adc_saturated) = cols[i]
        rec.samples_total = samples_total
        rec.samples_lost = 0
        rec.on_samples_lost = 0
        rec.__class__ = PeriodRecord
        return rec  # type: ignore[return-value]

    def process(self, window: np.ndarray, period_index: int, t_s: float) -> PeriodRecord:
        """One window (any length, any gate pattern) -> its record."""
        if len(window) == 0:
            return PeriodRecord(period_index, t_s, math.nan, math.nan, math.nan, math.nan, 0, 0, 0.0, 0)
        rows = self.reduce(window.reshape(1, -1))
        return self.record(rows, 0, period_index, t_s, len(window))

    def measure(
        self, window: np.ndarray, period_index: int, t_s: float, first_seq: int, expected: int,
        duty_hint: float = math.nan,
    ) -> PeriodRecord:
        """The control window of samples first_seq .. first_seq + expected - 1 from those that arrived
        (`window`: any subset of them, in order). A whole window is `process`, bit for bit; one with
        holes is measured from what arrived if enough of its ON samples did (`enough_on_samples`),
        else its R_sma and V_s are NaN and the record is `unmeasured`. `duty_hint` (the duty sent
        for this period) places an ON edge that fell into a hole."""
        if len(window) == expected:
            return self.process(window, period_index, t_s)
        return self._partial(window, period_index, t_s, first_seq, expected, duty_hint)

    def _partial(
        self, window: np.ndarray, k: int, t_s: float, first_seq: int, expected: int, duty_hint: float
    ) -> PeriodRecord:
        pos = window["seq"].astype(np.int64) - first_seq
        keep = (pos >= 0) & (pos < expected)
        if not keep.all():   # never from the ring (it returns the asked range); a caller's slip
            window, pos = window[keep], pos[keep]
        hint = round(duty_hint * self.samples_per_period) if math.isfinite(duty_hint) else expected
        out_f, out_i = np.empty(5), np.empty(3, dtype=np.int64)
        # contiguous copies of the fields: one array type for numba whatever the window (an empty or a
        # one-sample view is contiguous, a longer one strided), so nothing compiles inside a period
        col = np.ascontiguousarray
        _reduce_partial(
            col(pos), col(window["gate"]), col(window["vd_code"]), col(window["vs_code"]), col(window["tamb_code"]),
            col(window["enc_count"]), expected, hint, self.drop, self.vd_per_code, self.vs_per_code, self._method,
            self._coefficients, _MIN_SUPPLY_V, self.full_scale, self.tamb_c_per_code, self.tamb_offset_c,
            self.mm_per_count, self.samples_per_period, ENOUGH_NUM, ENOUGH_DEN, FIT_MIN_SAMPLES, out_f, out_i,
        )
        supply_v, resistance_ohm, tamb_c, displacement_mm, duty = out_f.tolist()
        used, saturated, on_whole = out_i.tolist()
        return _new_record(k, t_s, supply_v, resistance_ohm, tamb_c, displacement_mm, used, len(window), duty,
                           saturated, expected - len(window), on_whole - used)


@njit(cache=True, nogil=True)
def _reduce_partial(
    pos: np.ndarray, gate_in: np.ndarray, vd_code: np.ndarray, vs_code: np.ndarray, tamb_code: np.ndarray,
    enc: np.ndarray, expected: int, hint_on: int, drop: int, vd_per_code: float, vs_per_code: float, method: int,
    c: np.ndarray, min_supply_v: float, full_scale: int, tamb_c_per_code: float, tamb_offset_c: float,
    mm_per_count: float, samples_per_period: int, enough_num: int, enough_den: int, fit_min: int,
    out_f: np.ndarray, out_i: np.ndarray,
) -> None:
    """A control window with holes: the samples at positions `pos` of `expected` arrived.
    out_f = (supply_v, resistance_ohm, tamb_c, displacement_mm, duty_applied),
    out_i = (samples_used, adc_saturated, usable ON samples of the whole window)."""
    n = pos.size
    present = np.zeros(expected, dtype=np.bool_)
    gate = np.zeros(expected, dtype=np.bool_)
    vs = np.zeros(expected)
    vd = np.zeros(expected)
    tamb_sum = 0
    sat = 0
    for i in range(n):
        p = pos[i]
        present[p] = True
        gate[p] = gate_in[i] != 0
        vs[p] = vs_code[i] * vs_per_code
        vd[p] = vd_code[i] * vd_per_code
        tamb_sum += tamb_code[i]
        if vd_code[i] >= full_scale or vd_code[i] < -full_scale:
            sat |= 1
        if vs_code[i] >= full_scale or vs_code[i] < -full_scale:
            sat |= 2
        if tamb_code[i] >= full_scale or tamb_code[i] < -full_scale:
            sat |= 4
    # the gate of the samples that did not arrive: the ON time is one run from the period's start (the
    # sawtooth PWM of A.2.1), so a hole between ON samples is ON, one after an OFF sample is OFF, and
    # an ON edge that fell into a hole lies at the duty sent (`hint_on` samples), clipped to the hole
    j = 0
    while j < expected:
        if present[j]:
            j += 1
            continue
        s = j
        while j < expected and not present[j]:
            j += 1
        if s > 0 and not gate[s - 1]:
            continue
        upto = j if j < expected and gate[j] else min(max(hint_on, s), j)
        for q in range(s, upto):
            gate[q] = True
    # usable: ON, and not among the first `drop` of its run (as the whole-window reduction)
    usable = np.zeros(expected, dtype=np.bool_)
    run = 0
    gates = 0
    on_whole = 0
    used = 0
    for j in range(expected):
        if gate[j]:
            run += 1
            gates += 1
        else:
            run = 0
        if run > drop:
            usable[j] = True
            on_whole += 1
            if present[j]:
                used += 1
    supply_v = np.nan
    resistance_ohm = np.nan
    need = max(1, -(-on_whole * enough_num // enough_den))
    if used > 0 and used >= need:
        vs_buf = np.zeros(expected)
        r_buf = np.zeros(expected)
        ok = 0
        for j in range(expected):
            if usable[j] and present[j]:
                vs_buf[j] = vs[j]
                if vs[j] > 0.0:
                    ratio = vd[j] / vs[j]
                    if method == kernel.METHOD_POLYNOMIAL:
                        r_buf[j] = (c[2] * ratio + c[3]) * ratio + c[4]
                    else:
                        x = ratio + c[1]
                        r_buf[j] = c[0] * x / (1.0 - x)
                    ok += 1
        stack = np.empty((64, 3), dtype=np.int64)
        values = np.empty(64)
        # the sums pairwise, as the whole-window reduction: nothing usable lost is its result, bit for bit
        supply_v = (0.0 + kernel.pairwise_sum(vs_buf, expected, stack, values)) / used
        if supply_v <= min_supply_v:
            resistance_ohm = np.nan
        elif used == on_whole or ok < fit_min:
            resistance_ohm = (0.0 + kernel.pairwise_sum(r_buf, expected, stack, values)) / used
        else:
            resistance_ohm = _whole_run_mean(usable, present, vs, r_buf)
    else:
        used = 0
    out_f[0] = supply_v
    out_f[1] = resistance_ohm
    out_f[2] = tamb_sum * (tamb_c_per_code / n) - tamb_offset_c if n else np.nan
    out_f[3] = enc[n - 1] * mm_per_count if n else np.nan
    out_f[4] = gates / samples_per_period
    out_i[0] = used
    out_i[1] = sat
    out_i[2] = on_whole


@njit(cache=True, nogil=True)
def _whole_run_mean(usable: np.ndarray, present: np.ndarray, vs: np.ndarray, r_ohm: np.ndarray) -> float:
    """The mean R_sma over the whole ON run's usable positions from the usable samples that arrived: a
    least-squares quadratic in time through them. R moves within a pulse (the wire heats, and near the
    peak R(T) bends), so the plain mean of a part of the run is the R of another moment than the run's
    mean, which T_on pairs with (docs/degraded-periods.md). Time is centred on the run and scaled to
    [-1/2, 1/2], which keeps the 3x3 normal equations well conditioned."""
    lo, hi, count, total = -1, -1, 0, 0.0
    for j in range(usable.size):
        if usable[j]:
            lo = j if lo < 0 else lo
            hi = j
            count += 1
            total += j
    centre = total / count
    scale = max(1.0, float(hi - lo))
    a = np.zeros((3, 3))
    b = np.zeros(3)
    m1 = 0.0
    m2 = 0.0
    for j in range(usable.size):
        if not usable[j]:
            continue
        x = (j - centre) / scale
        m1 += x
        m2 += x * x
        if present[j] and vs[j] > 0.0:
            powers = (1.0, x, x * x)
            for p in range(3):
                b[p] += powers[p] * r_ohm[j]
                for q in range(3):
                    a[p, q] += powers[p] * powers[q]
    det = _det3(a[0, 0], a[0, 1], a[0, 2], a[1, 0], a[1, 1], a[1, 2], a[2, 0], a[2, 1], a[2, 2])
    # Cramer's rule: b in column p gives coefficient p
    c0 = _det3(b[0], a[0, 1], a[0, 2], b[1], a[1, 1], a[1, 2], b[2], a[2, 1], a[2, 2]) / det
    c1 = _det3(a[0, 0], b[0], a[0, 2], a[1, 0], b[1], a[1, 2], a[2, 0], b[2], a[2, 2]) / det
    c2 = _det3(a[0, 0], a[0, 1], b[0], a[1, 0], a[1, 1], b[1], a[2, 0], a[2, 1], b[2]) / det
    return c0 + c1 * (m1 / count) + c2 * (m2 / count)


@njit(cache=True, nogil=True)
def _det3(a: float, b: float, c: float, d: float, e: float, f: float, g: float, h: float, i: float) -> float:
    return a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)


def enough_on_samples(on_whole: int) -> int:
    """How many usable ON samples of the `on_whole` a whole window holds must arrive to measure the
    period from them (docs/degraded-periods.md: the noise and the bias of a partial ON average)."""
    return max(1, -(-on_whole * ENOUGH_NUM // ENOUGH_DEN))
