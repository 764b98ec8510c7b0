"""The data processor (A.2.2): one window of 5 kHz samples -> one 25 Hz PeriodRecord.

R_sma is computed per ON sample and averaged, dropping the first `drop_on_samples` samples of every
ON run (the MOSFET/op-amp transient of Fig. A.14). T_amb is averaged over all samples of the window
(the thermocouple does not depend on the gate), the encoder is read at the window's end.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from smad.processing.record import PeriodRecord
from smad.processing.resistance import resistance_function

_MIN_SUPPLY_V = 0.5  # below this V_s the bridge ratio is meaningless


class DataProcessor:
    def __init__(self, cfg: Mapping[str, Any]) -> None:
        proc, chain = cfg["processing"], cfg["chain"]
        adc = chain["adc"]
        volts_per_code = adc["range_v"] / (2 ** (adc["bits"] - 1) - 1) / proc["adc_gain_correction"]
        self.full_scale = 2 ** (adc["bits"] - 1) - 1
        self.vd_per_code = volts_per_code / proc["vd_gain"]
        self.vs_per_code = volts_per_code / proc["vs_gain"]
        tc = chain["thermocouple"]
        self.tamb_c_per_code = volts_per_code * tc["c_per_v"]
        self.tamb_offset_c = tc["offset_c"]
        self.mm_per_count = 1.0 / chain["encoder_counts_per_mm"]
        self.drop = proc["drop_on_samples"]
        self.samples_per_period = cfg["rates"]["sample_hz"] // cfg["rates"]["pwm_hz"]
        self.resistance = resistance_function(proc)

    def usable_on(self, gate: np.ndarray) -> np.ndarray | slice:
        """Indices of ON samples after the transient of each ON run."""
        on = np.flatnonzero(gate)
        if len(on) == 0:
            return on
        if on[-1] - on[0] + 1 == len(on):  # the usual case: one ON run per period
            return slice(int(on[0]) + self.drop, int(on[-1]) + 1)
        g = gate.astype(bool)
        rising = np.flatnonzero(g & ~np.concatenate(([False], g[:-1])))
        keep = g.copy()
        for d in range(self.drop):
            idx = rising + d
            keep[idx[idx < len(keep)]] = False
        return np.flatnonzero(keep & g)

    def process(self, window: np.ndarray, period_index: int, t_s: float) -> PeriodRecord:
        gate = window["gate"]
        use = self.usable_on(gate)
        vd_codes = window["vd_code"][use]
        vs_codes = window["vs_code"][use]
        n_used = len(vd_codes)
        saturated = 0
        fs = self.full_scale
        if n_used:
            vs = vs_codes * self.vs_per_code
            supply_v = float(np.add.reduce(vs)) / n_used
            # codes are int16: full scale is reached at +fs or at -fs-1
            if vd_codes.max() >= fs or vd_codes.min() < -fs:
                saturated |= 1
            if vs_codes.max() >= fs or vs_codes.min() < -fs:
                saturated |= 2
            if supply_v > _MIN_SUPPLY_V:
                r = self.resistance((vd_codes * self.vd_per_code) / vs)
                resistance_ohm = float(np.add.reduce(r)) / n_used
            else:
                resistance_ohm = math.nan
        else:
            supply_v = resistance_ohm = math.nan
        tamb_codes = window["tamb_code"]
        n_window = len(tamb_codes)
        if n_window and (tamb_codes.max() >= fs or tamb_codes.min() < -fs):
            saturated |= 4
        tamb_c = math.nan
        if n_window:
            mean_code = float(np.add.reduce(tamb_codes, dtype=np.int64)) / n_window
            tamb_c = mean_code * self.tamb_c_per_code - self.tamb_offset_c
        displacement_mm = float(window["enc_count"][-1]) * self.mm_per_count if len(window) else math.nan
        return PeriodRecord(
            period_index=period_index,
            t_s=t_s,
            supply_v=supply_v,
            resistance_ohm=resistance_ohm,
            tamb_c=tamb_c,
            displacement_mm=displacement_mm,
            samples_used=n_used,
            samples_total=len(window),
            duty_applied=float(np.count_nonzero(gate)) / self.samples_per_period,
            adc_saturated=saturated,
        )
