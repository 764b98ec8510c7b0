"""The steady periods of a lockstep batch as one compiled step for all its rows (docs/multichannel.md, speed).

Most periods of a trial are alike: no command, no fault, no transition, a healthy link. For the
priming controllers (`priming`, `priming-thesis`: IDLE, PREHEAT while trg.R does not fire, MAINTAIN,
ACTUATE, COOLDOWN) and `no-priming` (IDLE, ACTUATE, COOLDOWN) such a period is ControlPipeline.step ->
ControllerCore.step -> Supervisor.check/govern on plain floats; `steady_step` runs exactly those
operations, in the same order on the same doubles, for every row at once, so the results are the same
bit for bit. The rows' state lives in arrays while they are steady (`SteadyRows`), and is written back
to their Python objects (controller, supervisor, pipeline) the moment a row leaves: a command is due,
its state is one the kernel does not run (FAULT), or its step would change anything the kernel does
not do (a transition, a fault, a NaN where Python would raise). Such a step is not committed: the row's
period runs on the per-row path, from the objects, as before. A board's channels go together (the
group policy is per board): one row that leaves takes its board with it.

This module reads the internals of those exact classes (and of Supervisor and ControlPipeline): a change
to one of their steps must be made here too. tests/test_steady_rows.py runs both paths and compares them
bit for bit (it fails on a one-ulp change).
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numba import njit

from smad.control.base import State
from smad.control.no_priming import NoPrimingController
from smad.control.priming import PrimingController, PrimingThesisController
from smad.plant import hysteresis as _loops

# the controllers whose steady periods the kernel runs (exact types: a subclass may change any step)
STEADY_TYPES = (PrimingController, PrimingThesisController, NoPrimingController)
# PrimingController._observables, in its order; ControllerCore's (no-priming) are the first nine
OBS_NAMES = ("t_est_c", "t_on_c", "t_ref_c", "t_peak_c", "stress_est_mpa", "power_w", "c_scaling",
             "duty_wanted", "r_old_ohm", "xi_est", "stress_raw_mpa", "guard_c")
CORE_OBS = 9
STATE_CODES = (State.IDLE, State.PREHEAT, State.MAINTAIN, State.ACTUATE, State.COOLDOWN, State.FAULT)
STATE_NAMES = np.array([s.value for s in STATE_CODES], dtype=object)
_IDLE, _PREHEAT, _MAINTAIN, _ACTUATE, _COOLDOWN = 0, 1, 2, 3, 4
_STEADY_STATES = {State.IDLE: _IDLE, State.PREHEAT: _PREHEAT, State.MAINTAIN: _MAINTAIN, State.ACTUATE: _ACTUATE,
                  State.COOLDOWN: _COOLDOWN}

# float state, one column each
(F_TAMB, F_TEMP, F_DIST, F_LAST_R, F_LAST_V, F_R, F_T_ON, F_T_TOP, F_DUTY_CMD, F_POWER_CMD, F_DUTY_WANTED,
 F_T_REF, F_R_OLD, F_STRESS, F_STRESS_RAW, F_T_PEAK, F_XI, F_GUARD, F_C_SCALING, F_CEILING, F_LOOPS_XI,
 F_SUP_R, F_SUP_V, F_E_SUM, F_LAST_T, F_DUTY_SENT, F_D_R1, F_D_T1, F_D_R2, F_D_T2, F_T_TOP_MAX) = range(31)
NF = 31
# int state
I_STATE, I_LAST_K, I_LAST_SAMPLE_K, I_E_LEN, I_E_OLDEST, I_MAINT, I_W_LEN, I_W_HEAD, I_LINK = range(9)
NI = 9
# per-row constants
(C_SPP, C_G, C_CAP, C_DT_IN, C_A_IN, C_GAIN, C_PLIM, C_MIN_DUTY, C_COOL, C_ACT_RATE, C_DT, C_T_BUFFER,
 C_GUARD_ON, C_HYST, C_LOOPS, C_STEP_RATE, C_RISE_RATE, C_RELEASE,
 C_MA, C_MB, C_MC, C_T0M, C_DRM_DT, C_R0M, C_R0A, C_T0A, C_DRA_DT, C_DRA_DS, C_DRM_DS, C_RSCALE,
 C_LA, C_LB, C_LC, C_LSHIFT, C_LBCOOL,
 C_S0, C_DS, C_NTAB, C_TAB_OFF, C_PT0, C_PDT, C_PNT, C_PR0, C_PDR, C_PNR, C_PSI_OFF, C_S_LO, C_S_HI,
 C_R_MIN, C_R_MAX, C_V_MIN, C_V_MAX, C_TA_MIN, C_TA_MAX, C_T_MAX, C_FALL, C_STEADY, C_SETTLE, C_NWIN,
 C_NEN, C_P_SUS, C_PERIOD, C_FLOOR, C_PREDICTIVE, C_LOOKAHEAD, C_WIN_HI, C_PRE_RATE, C_NO_PRIMING) = range(68)
NC = 68


_TABLES: weakref.WeakKeyDictionary[Any, tuple[np.ndarray, np.ndarray]] = weakref.WeakKeyDictionary()


def _tables(inv: Any) -> tuple[np.ndarray, np.ndarray]:
    """An InverseModel's f and Ψ tables as arrays, once per model (Ψ is ~10^5 values)."""
    out = _TABLES.get(inv)
    if out is None:
        out = _TABLES[inv] = (np.array(inv._t_peak, dtype=np.float64), np.array(inv._psi, dtype=np.float64))
    return out


class SteadyRows:
    """The steady rows of one lockstep batch: their state as arrays, loaded from and stored to the
    rows' pipelines (module docstring). `board_of[i]` is row i's board (= i for one channel)."""

    def __init__(self, pipelines: Sequence[Any], board_of: np.ndarray, n_periods_total: int,
                 steady_ok: np.ndarray | None = None, boards_mode: bool = False,
                 board_check: Callable[[int], bool] | None = None) -> None:
        rows = len(pipelines)
        self.pipelines = list(pipelines)
        self.rows = rows
        self.board_of = np.ascontiguousarray(board_of, dtype=np.int64)
        self.supported = np.array([type(p.controller) in STEADY_TYPES for p in pipelines], dtype=bool)
        self.priming = [type(p.controller) is not NoPrimingController for p in pipelines]
        self.fast = np.zeros(rows, dtype=bool)          # the arrays hold the row's state (not its objects)
        self.steady_ok = self.supported.copy() if steady_ok is None else self.supported & steady_ok
        self.boards_mode = boards_mode    # a board's channels step past their trial's end (the host keeps them)
        self.board_check = board_check    # what else a board needs to enter (its group has nothing pending)
        self.n_boards = int(self.board_of.max()) + 1 if rows else 0
        self.members = [np.flatnonzero(self.board_of == b).tolist() for b in range(self.n_boards)]
        self.board_supported = [bool(self.steady_ok[m].all()) for m in self.members]
        self.fs = np.zeros((rows, NF))
        self.is_ = np.zeros((rows, NI), dtype=np.int64)
        self.cst = np.zeros((rows, NC))
        n_win = max([p.supervisor._window.maxlen for p in pipelines] + [1])
        n_en = max([p.supervisor._n_energy for p in pipelines] + [1])
        self.win = np.zeros((rows, n_win, 3))
        self.energy = np.zeros((rows, n_en))
        self.stack_u = np.zeros((rows, _loops.DEPTH))
        self.stack_xi = np.zeros((rows, _loops.DEPTH))
        self.depth = np.full(rows, 2, dtype=np.int64)
        self.extreme_u = np.zeros(rows)
        # what steady_step produced for a row in this period (read where `committed`)
        self.committed = np.zeros(rows, dtype=bool)
        self.gov_last = np.zeros(rows, dtype=bool)
        # the batch's record of steady periods: (period, row) -> what the per-row path would have kept
        self.mask = np.zeros((n_periods_total, rows), dtype=bool)
        self.cols = np.zeros((n_periods_total, rows, 6))
        self.obs = np.zeros((n_periods_total, rows, len(OBS_NAMES)))
        self.state = np.zeros((n_periods_total, rows), dtype=np.int8)
        self.governor = np.zeros((n_periods_total, rows), dtype=bool)
        tables: dict[int, tuple[int, int]] = {}
        f_parts: list[np.ndarray] = []
        psi_parts: list[np.ndarray] = []
        f_len = psi_len = 0
        for i, p in enumerate(pipelines):
            if not self.supported[i]:
                continue
            if not self.priming[i]:
                self._constants(i, p, 0, 0)
                continue
            inv = p.controller.inverse
            if id(inv) not in tables:
                tables[id(inv)] = (f_len, psi_len)
                f_tab, psi_tab = _tables(inv)
                f_parts.append(f_tab)
                psi_parts.append(psi_tab)
                f_len += len(f_tab)
                psi_len += len(psi_tab)
            self._constants(i, p, *tables[id(inv)])
        # f (T_peak over stress) and Ψ of every inverse model the rows use, end to end
        self.t_peak_tab = np.concatenate(f_parts) if f_parts else np.zeros(1)
        self.psi_tab = np.concatenate(psi_parts) if psi_parts else np.zeros(1)

    def _constants(self, i: int, p: Any, tab_off: int, psi_off: int) -> None:
        c = self.cst[i]
        ctl, sup = p.controller, p.supervisor
        inner = ctl.inner
        c[C_SPP], c[C_G], c[C_CAP], c[C_DT_IN], c[C_A_IN] = (ctl.samples_per_period, inner.conductance_w_c,
                                                             inner.capacity_j_c, inner.dt_s, inner.a)
        c[C_GAIN], c[C_PLIM], c[C_MIN_DUTY], c[C_COOL] = (inner.gain_w_c, inner.power_limit_w, ctl.min_duty,
                                                          ctl.cooldown_margin_c)
        c[C_ACT_RATE], c[C_DT] = ctl.actuation_rate_c_s, ctl.dt_s
        c[C_R_MIN], c[C_R_MAX], c[C_V_MIN], c[C_V_MAX] = sup.r_min, sup.r_max, sup.v_min, sup.v_max
        c[C_TA_MIN], c[C_TA_MAX], c[C_T_MAX] = sup.tamb_min, sup.tamb_max, sup.t_max
        c[C_FALL], c[C_STEADY], c[C_SETTLE], c[C_NWIN] = (sup.fall_ohm, sup.tref_steady_c, sup.settle_periods,
                                                          sup._window.maxlen)
        c[C_NEN], c[C_P_SUS], c[C_PERIOD] = sup._n_energy, sup.p_sustained_w, sup.period_s
        det = ctl.detector
        c[C_FLOOR], c[C_PREDICTIVE], c[C_LOOKAHEAD] = det.floor_c, float(det.predictive), det.lookahead
        c[C_WIN_HI] = ctl.peak_window_c[1]
        c[C_NO_PRIMING] = float(not self.priming[i])
        # the constants must be what the objects compute with, exactly: a float() of each is the same double
        for j in (C_SETTLE, C_NWIN, C_NEN, C_SPP):
            assert float(int(c[j])) == c[j]
        if not self.priming[i]:
            return
        inv = ctl.inverse
        m = inv.model
        c[C_PRE_RATE] = ctl.preheat_rate_c_s
        c[C_GUARD_ON], c[C_HYST] = float(ctl.thermal_guard), float(ctl.hysteresis)
        c[C_LOOPS] = float(ctl.loops is not None)
        c[C_STEP_RATE], c[C_RISE_RATE], c[C_RELEASE] = ctl.step_rate_mpa, ctl.rise_rate_mpa_s, ctl.guard_release_c
        c[C_MA], c[C_MB], c[C_MC] = m.a_per_c, m.b_c_per_mpa, m.c_c
        c[C_T0M], c[C_DRM_DT], c[C_R0M], c[C_R0A], c[C_T0A] = m.t0m_c, m.drm_dt_ohm_c, m.r0m_ohm, m.r0a_ohm, m.t0a_c
        c[C_DRA_DT], c[C_DRA_DS], c[C_DRM_DS], c[C_RSCALE] = (m.dra_dt_ohm_c, m.dra_dstress_ohm_mpa,
                                                              m.drm_dstress_ohm_mpa, m.resistance_scale)
        loops = ctl.loops
        if loops is not None:
            c[C_LA], c[C_LB], c[C_LC] = loops.a, loops.b, loops.c
            c[C_LSHIFT], c[C_LBCOOL] = loops.shift, loops.b_cool
        c[C_S0], c[C_DS], c[C_NTAB], c[C_TAB_OFF] = inv._s0, inv._ds, len(inv._t_peak) - 1, tab_off
        c[C_PT0], c[C_PDT], c[C_PNT] = inv._t0, inv._dt, inv._nt
        c[C_PR0], c[C_PDR], c[C_PNR] = inv._r0, inv._dr, inv._nr
        c[C_PSI_OFF], c[C_S_LO], c[C_S_HI] = psi_off, inv.stress_lo_mpa, inv.stress_hi_mpa
        for j in (C_NTAB, C_PNT, C_PNR):
            assert float(int(c[j])) == c[j]

    def obs_count(self, i: int) -> int:
        """How many of OBS_NAMES row i's controller reports."""
        return len(OBS_NAMES) if self.priming[i] else CORE_OBS

    # ------------------------------------------------------------------ objects <-> arrays
    def can_enter(self, i: int, k: int) -> bool:
        """Row i's objects are in a state steady_step runs, at the start of period k."""
        p = self.pipelines[i]
        ctl, sup = p.controller, p.supervisor
        return (p.fault is None and p.hold is None and not p._probe_pending and not p._probe_running
                and not p.link._recent and sup._missed_ok and sup.unmeasured_in_row == 0
                and not ctl._pending and ctl.state in _STEADY_STATES and ctl.last_period_index == k - 1)

    def load(self, i: int) -> None:
        p = self.pipelines[i]
        ctl, sup = p.controller, p.supervisor
        inner = ctl.inner
        f, n = self.fs[i], self.is_[i]
        f[F_TAMB], f[F_TEMP], f[F_DIST], f[F_LAST_R], f[F_LAST_V] = (ctl.tamb_c, inner.temp_c, inner.disturbance_w,
                                                                     ctl.last_r_ohm, ctl.last_supply_v)
        f[F_R], f[F_T_ON], f[F_T_TOP], f[F_DUTY_CMD], f[F_POWER_CMD] = (ctl.r_ohm, ctl.t_on_c, ctl.t_top_c,
                                                                        ctl.duty_cmd, ctl.power_cmd_w)
        f[F_DUTY_WANTED], f[F_T_REF], f[F_R_OLD], f[F_STRESS] = (ctl.duty_wanted, ctl.t_ref_c, ctl.r_old_ohm,
                                                                 ctl.stress_est_mpa)
        f[F_T_PEAK], f[F_C_SCALING], f[F_CEILING] = ctl.t_peak_c, ctl.c_scaling, ctl.ceiling_c
        f[F_LAST_T], f[F_DUTY_SENT] = ctl.last_t_s, p._duty_sent
        det = ctl.detector
        f[F_D_R1], f[F_D_T1], f[F_D_R2], f[F_D_T2] = det.r1, det.t1, det.r2, det.t2
        self.cst[i, C_T_BUFFER] = ctl.t_buffer_c
        primed = self.priming[i]
        if primed:
            f[F_STRESS_RAW], f[F_XI], f[F_GUARD], f[F_T_TOP_MAX] = (ctl.stress_raw_mpa, ctl.xi_est, ctl.guard_c,
                                                                    ctl.t_top_max_c)
            self.is_[i, I_LAST_SAMPLE_K] = ctl._last_sample_k
        loops = ctl.loops if primed else None
        if loops is not None:
            f[F_LOOPS_XI] = loops.xi
            self.stack_u[i] = loops.stack_u[0]
            self.stack_xi[i] = loops.stack_xi[0]
            self.depth[i] = loops.depth[0]
            self.extreme_u[i] = loops.extreme_u[0]
        f[F_SUP_R], f[F_SUP_V] = sup._last_rv
        ring = sup._energy_ring
        self.energy[i, :len(ring)] = ring
        f[F_E_SUM] = sup._energy_sum_j
        n[I_E_LEN], n[I_E_OLDEST] = len(ring), sup._energy_oldest
        n[I_STATE] = _STEADY_STATES[ctl.state]
        n[I_LAST_K] = ctl.last_period_index if ctl.last_period_index is not None else -1
        n[I_MAINT] = sup._maintain_periods
        window = sup._window
        for j, w in enumerate(window):
            self.win[i, j] = w
        n[I_W_LEN], n[I_W_HEAD] = len(window), 0
        n[I_LINK] = 0
        self.fast[i] = True

    def store(self, i: int) -> None:
        """Row i's state back into its objects; from here on they hold it."""
        if not self.fast[i]:
            return
        self.fast[i] = False
        p = self.pipelines[i]
        ctl, sup = p.controller, p.supervisor
        inner = ctl.inner
        f, n = self.fs[i].tolist(), self.is_[i].tolist()
        ctl.tamb_c, inner.temp_c, inner.disturbance_w = f[F_TAMB], f[F_TEMP], f[F_DIST]
        ctl.last_r_ohm, ctl.last_supply_v, ctl.r_ohm = f[F_LAST_R], f[F_LAST_V], f[F_R]
        ctl.t_on_c, ctl.t_top_c, ctl.duty_cmd, ctl.power_cmd_w = f[F_T_ON], f[F_T_TOP], f[F_DUTY_CMD], f[F_POWER_CMD]
        ctl.duty_wanted, ctl.t_ref_c, ctl.r_old_ohm = f[F_DUTY_WANTED], f[F_T_REF], f[F_R_OLD]
        ctl.stress_est_mpa, ctl.t_peak_c = f[F_STRESS], f[F_T_PEAK]
        ctl.c_scaling, ctl.ceiling_c = f[F_C_SCALING], f[F_CEILING]
        ctl.last_t_s = f[F_LAST_T]
        det = ctl.detector
        det.r1, det.t1, det.r2, det.t2 = f[F_D_R1], f[F_D_T1], f[F_D_R2], f[F_D_T2]
        ctl.state = STATE_CODES[n[I_STATE]]
        ctl.last_period_index = n[I_LAST_K] if n[I_LAST_K] >= 0 else None
        primed = self.priming[i]
        if primed:
            ctl.stress_raw_mpa, ctl.xi_est, ctl.guard_c, ctl.t_top_max_c = (f[F_STRESS_RAW], f[F_XI], f[F_GUARD],
                                                                            f[F_T_TOP_MAX])
            ctl._last_sample_k = n[I_LAST_SAMPLE_K]
        loops = ctl.loops if primed else None
        if loops is not None:
            loops.xi = f[F_LOOPS_XI]
            loops.stack_u[0] = self.stack_u[i]
            loops.stack_xi[0] = self.stack_xi[i]
            loops.depth[0] = self.depth[i]
            loops.extreme_u[0] = self.extreme_u[i]
        sup._last_rv = (f[F_SUP_R], f[F_SUP_V])
        sup._energy_ring = self.energy[i, :n[I_E_LEN]].tolist()
        sup._energy_oldest = n[I_E_OLDEST]
        sup._energy_sum_j = f[F_E_SUM]
        sup._maintain_periods = n[I_MAINT]
        window = sup._window
        window.clear()
        size = int(self.cst[i, C_NWIN])
        for j in range(n[I_W_LEN]):
            window.append(tuple(self.win[i, (n[I_W_HEAD] + j) % size].tolist()))
        # what every steady period did to the pipeline: its duty sent, a whole period counted
        p._duty_sent = f[F_DUTY_SENT]
        p._samples_seen = True
        p._events = []
        p.link.periods += n[I_LINK]
        sup.governor_active = bool(self.gov_last[i])
        self.is_[i, I_LINK] = 0

    def period(self, reduced: Any, k: int, t0: float, samples_total: int, t_control: float,
               next_command_t_s: np.ndarray, n_periods: np.ndarray, blocked: np.ndarray,
               next_duty: np.ndarray, last_sample_t_s: np.ndarray, t_next: float) -> list[int]:
        """Period k of every steady row whose board can take it (no command due, samples arrived, nothing
        latched); `reduced`: this period's ReducedRows of all rows, or [(ReducedRows, rows)] per kind
        of electronics. The steady rows write their duty into next_duty; the rows left for the per-row
        path come back, their objects holding their state."""
        if not isinstance(reduced, list):
            sv, r, ta, used, dapp, sat, disp = (reduced.supply_v, reduced.resistance_ohm, reduced.tamb_c,
                                                reduced.samples_used, reduced.duty_applied, reduced.adc_saturated,
                                                reduced.displacement_mm)
        else:
            sv, r, ta, dapp, disp = (np.empty(self.rows) for _ in range(5))
            used, sat = np.empty(self.rows, dtype=np.int64), np.empty(self.rows, dtype=np.int64)
            for red, rows in reduced:
                sv[rows], r[rows], ta[rows], used[rows] = red.supply_v, red.resistance_ohm, red.tamb_c, red.samples_used
                dapp[rows], sat[rows], disp[rows] = red.duty_applied, red.adc_saturated, red.displacement_mm
        slow = steady_step(
            self.fast, self.steady_ok, next_command_t_s, n_periods, blocked, self.boards_mode, t_control, t_next,
            self.board_of, self.n_boards, k, t0, samples_total, sv, r, ta, used, dapp, sat, disp, self.fs, self.is_,
            self.cst, self.stack_u, self.stack_xi, self.depth, self.extreme_u, self.win, self.energy,
            self.t_peak_tab, self.psi_tab, next_duty, last_sample_t_s, self.committed, self.mask[k], self.cols[k],
            self.obs[k], self.state[k], self.governor[k], self.gov_last)
        if not slow:
            return []
        left = ~self.committed
        for i in np.flatnonzero(self.fast & left).tolist():
            self.store(i)
        return np.flatnonzero(left).tolist()

    def enter(self, slow_rows: Sequence[int], k_next: int) -> None:
        """Load the boards of these rows whose every row can take period k_next on the steady path."""
        board_of, members = self.board_of, self.members
        seen = -1
        for i in slow_rows:
            b = board_of[i]
            if b == seen or not self.board_supported[b]:
                continue
            seen = b
            rows = members[b]
            if all(self.can_enter(j, k_next) for j in rows) and (self.board_check is None or self.board_check(b)):
                for j in rows:
                    self.load(j)


@njit(cache=True, nogil=True, inline="always")
def _pmax(a: float, b: float) -> float:
    return b if b > a else a      # Python's max(a, b)


@njit(cache=True, nogil=True, inline="always")
def _pmin(a: float, b: float) -> float:
    return b if b < a else a      # Python's min(a, b)


@njit(cache=True, nogil=True)
def _interp_stress(tab: np.ndarray, off: int, n: int, s0: float, ds: float, stress: float) -> float:
    x = (stress - s0) / ds
    if x <= 0.0:
        return tab[off]
    if x >= n:
        return tab[off + n]
    i = int(x)
    w = x - i
    return tab[off + i] + w * (tab[off + i + 1] - tab[off + i])


@njit(cache=True, nogil=True)
def _psi(c: np.ndarray, tab: np.ndarray, temp_c: float, r_ohm: float) -> float:
    x = (temp_c - c[C_PT0]) / c[C_PDT]
    y = (r_ohm - c[C_PR0]) / c[C_PDR]
    nr = int(c[C_PNR])
    xmax = int(c[C_PNT]) - 1
    ymax = nr - 1
    x = 0.0 if x < 0.0 else (float(xmax) if x > xmax else x)
    y = 0.0 if y < 0.0 else (float(ymax) if y > ymax else y)
    i = min(int(x), xmax - 1)
    j = min(int(y), ymax - 1)
    wx = x - i
    wy = y - j
    k = int(c[C_PSI_OFF]) + i * nr + j
    v00 = tab[k]
    v01 = tab[k + 1]
    v10 = tab[k + nr]
    v11 = tab[k + nr + 1]
    s = (v00 + wy * (v01 - v00)) + wx * ((v10 + wy * (v11 - v10)) - (v00 + wy * (v01 - v00)))
    lo, hi = c[C_S_LO], c[C_S_HI]
    return lo if s < lo else (hi if s > hi else s)


@njit(cache=True, nogil=True)
def _xi_heat(c: np.ndarray, temp_c: float, stress: float) -> float:
    x = c[C_MA] * (temp_c - c[C_MB] * stress - c[C_MC])
    if x > 60.0:
        return 0.0
    return 1.0 / (1.0 + math.exp(x))


@njit(cache=True, nogil=True)
def _psi_hysteresis(c: np.ndarray, tab: np.ndarray, temp_c: float, r_ohm: float, xi: float) -> float:
    rm0 = c[C_R0M] + (temp_c - c[C_T0M]) * c[C_DRM_DT]
    ra0 = c[C_R0A] + (temp_c - c[C_T0A]) * c[C_DRA_DT]
    slope = c[C_DRA_DS] + xi * (c[C_DRM_DS] - c[C_DRA_DS])
    s = (r_ohm / c[C_RSCALE] - ra0 - xi * (rm0 - ra0)) / slope
    lo, hi = c[C_S_LO], c[C_S_HI]
    if _xi_heat(c, temp_c, s) >= xi:
        return lo if s < lo else (hi if s > hi else s)
    return _psi(c, tab, temp_c, r_ohm)


@njit(cache=True, nogil=True)
def steady_step(
    fast: np.ndarray, steady_ok: np.ndarray, next_command_t_s: np.ndarray, n_periods: np.ndarray,
    blocked: np.ndarray, boards_mode: bool, t_control: float, t_next: float, board_of: np.ndarray, n_boards: int,
    k: int, t0: float, total: int,
    rec_v: np.ndarray, rec_r: np.ndarray, rec_tamb: np.ndarray, rec_used: np.ndarray, rec_duty: np.ndarray,
    rec_sat: np.ndarray, rec_disp: np.ndarray,
    fs: np.ndarray, is_: np.ndarray, cst: np.ndarray, stack_u: np.ndarray, stack_xi: np.ndarray, depth: np.ndarray,
    extreme_u: np.ndarray, win: np.ndarray, energy: np.ndarray, t_peak_tab: np.ndarray, psi_tab: np.ndarray,
    duty_out: np.ndarray, last_sample_t_s: np.ndarray, committed: np.ndarray, mask: np.ndarray, cols: np.ndarray,
    obs: np.ndarray, state_out: np.ndarray, governor: np.ndarray, gov_last: np.ndarray,
) -> int:
    """One steady period of every steady row whose board can take it (module docstring): a board goes
    when every row of it is steady and has no command due, no silence and no latch, and commits when
    every row stepped without leaving the steady path; its rows are untouched otherwise. Returns how many
    rows are left for the per-row path."""
    rows = fast.shape[0]
    go = np.ones(n_boards, dtype=np.bool_)
    for i in range(rows):
        if not (fast[i] and steady_ok[i] and not blocked[i]):
            go[board_of[i]] = False
        elif boards_mode:
            if not (k >= n_periods[i] or next_command_t_s[i] > t_control):
                go[board_of[i]] = False
        elif not (k < n_periods[i] and next_command_t_s[i] > t_control):
            go[board_of[i]] = False
    ok = np.zeros(rows, dtype=np.bool_)
    new_duty = np.empty(rows)
    nf = fs.shape[1]
    new_f = np.empty((rows, nf))
    new_i = np.empty((rows, is_.shape[1]), dtype=np.int64)
    w_push = np.zeros(rows, dtype=np.int64)         # 0: keep the window, 1: clear it, 2: push (r, t_ref, t_est)
    w_val = np.empty((rows, 3))
    e_val = np.empty(rows)
    e_slot = np.zeros(rows, dtype=np.int64)
    win_len = is_[:, I_W_LEN].copy()
    win_head = is_[:, I_W_HEAD].copy()
    stepped = np.zeros(rows, dtype=np.bool_)
    su = np.empty((rows, stack_u.shape[1]))
    sx = np.empty((rows, stack_u.shape[1]))
    dp = np.empty(rows, dtype=np.int64)
    ex = np.empty(rows)
    nan = np.nan
    for i in range(rows):
        committed[i] = False
        stepped[i] = False
        w_push[i] = 0
        if not go[board_of[i]]:
            continue
        c = cst[i]
        f = new_f[i]
        n = new_i[i]
        f[:] = fs[i]
        n[:] = is_[i]
        st = n[I_STATE]
        v = rec_v[i]
        r = rec_r[i]
        tamb_rec = rec_tamb[i]
        used = rec_used[i]
        dapp = rec_duty[i]
        sat = rec_sat[i]
        # ---- ControllerCore._measure
        if math.isfinite(tamb_rec):
            f[F_TAMB] = tamb_rec
        tamb = f[F_TAMB]
        temp = f[F_TEMP]
        if not math.isfinite(temp):
            temp = tamb
        n[I_LAST_K] = k
        f[F_LAST_T] = t0
        valid = used > 0 and r > 0.0 and v > 0.0
        if valid:
            f[F_LAST_R] = r
            f[F_LAST_V] = v
        f[F_R] = r if valid else nan
        spp = int(c[C_SPP])
        duty = dapp
        on_samples = duty * spp
        duty_cmd = f[F_DUTY_CMD]
        if total <= 0 or not math.isfinite(duty) or (total < spp and on_samples >= total - 0.5):
            duty = _pmax(duty_cmd, duty) if math.isfinite(duty) else duty_cmd
        if duty > 0.0:
            if valid:
                p_on = v * v / r
            elif f[F_LAST_R] > 0.0:
                p_on = math.pow(f[F_LAST_V], 2.0) / f[F_LAST_R]
            else:
                p_on = f[F_POWER_CMD] / duty_cmd if duty_cmd > 0.0 else 0.0
        else:
            p_on = 0.0
        dist, g, cap, dt = f[F_DIST], c[C_G], c[C_CAP], c[C_DT_IN]
        rise = p_on + dist - g * (temp - tamb)
        f[F_T_ON] = temp + 0.5 * duty * dt * rise / cap
        f[F_T_TOP] = temp + 0.5 * (2.0 * duty) * dt * rise / cap if duty > 0.0 else temp
        a = c[C_A_IN]
        temp = tamb + a * (temp - tamb) + (1.0 - a) * (duty * p_on + dist) / g
        f[F_TEMP] = temp
        # ---- the outer system
        heating = st in (_PREHEAT, _MAINTAIN, _ACTUATE)
        if heating:
            if not math.isfinite(temp):
                continue   # ControllerCore faults: the per-row path
            if st == _PREHEAT:
                # PrimingController._search_peak and PeakDetector.update on a period where trg.R does
                # not fire (when it fires, or the window's top is passed: a transition, the per-row path)
                if f[F_T_TOP] > f[F_T_TOP_MAX]:
                    f[F_T_TOP_MAX] = f[F_T_TOP]
                r_ohm = f[F_R]
                t_c = f[F_T_ON]
                if r_ohm > 0.0:
                    r1, t1, r2, t2 = f[F_D_R1], f[F_D_T1], f[F_D_R2], f[F_D_T2]
                    f[F_D_R2], f[F_D_T2], f[F_D_R1], f[F_D_T1] = r1, t1, r_ohm, t_c
                    if r1 > 0.0 and t1 >= c[C_FLOOR]:
                        if r_ohm - r1 <= 0.0:
                            continue   # fell: trg.R
                        if c[C_PREDICTIVE] != 0.0 and r2 > 0.0 and t_c > t1 > t2:
                            d_new = (r_ohm - r1) / (t_c - t1)
                            d_old = (r1 - r2) / (t1 - t2)
                            if d_old > 0.0 and d_new < d_old:
                                m_new = 0.5 * (t_c + t1)
                                m_old = 0.5 * (t1 + t2)
                                curvature = (d_new - d_old) / (m_new - m_old)
                                v_c = m_new - d_new / curvature
                                if v_c < t_c + c[C_LOOKAHEAD] * (t_c - t1):
                                    continue   # the vertex lies before the next sample: trg.R
                if f[F_T_REF] > c[C_WIN_HI]:
                    continue   # no peak in the window: a fault
                f[F_T_REF] += c[C_PRE_RATE] * c[C_DT]
            elif st == _ACTUATE:
                if c[C_NO_PRIMING] != 0.0 and math.isnan(f[F_T_PEAK]):
                    # NoPrimingController._outer: the thesis's detector until the first peak (when it
                    # fires the ceiling moves: the per-row path)
                    r_ohm = f[F_R]
                    if r_ohm > 0.0:
                        r1, t1 = f[F_D_R1], f[F_D_T1]
                        f[F_D_R2], f[F_D_T2], f[F_D_R1], f[F_D_T1] = r1, t1, r_ohm, f[F_T_ON]
                        if r1 > 0.0 and t1 >= c[C_FLOOR] and r_ohm - r1 <= 0.0:
                            continue
                step = c[C_ACT_RATE] * c[C_DT]
                t = f[F_T_REF]
                target = f[F_CEILING]
                f[F_T_REF] = target if abs(target - t) <= step else (t + step if target > t else t - step)
            else:
                stress = f[F_STRESS]
                t_on, t_top = f[F_T_ON], f[F_T_TOP]
                loops = c[C_LOOPS] != 0.0
                xi_on = nan
                xi_next = nan
                if loops:
                    stepped[i] = True
                    su[i] = stack_u[i]
                    sx[i] = stack_xi[i]
                    dp[i] = depth[i]
                    ex[i] = extreme_u[i]
                    lb = c[C_LB]
                    cool = c[C_LSHIFT] + (lb - c[C_LBCOOL]) * stress
                    xi_on = _loops.step(i, t_on - lb * stress, su, sx, dp, ex, c[C_LA], c[C_LC], cool)
                    _loops.step(i, t_top - lb * stress, su, sx, dp, ex, c[C_LA], c[C_LC], cool)
                    xi_next = _loops.step(i, temp - lb * stress, su, sx, dp, ex, c[C_LA], c[C_LC], cool)
                    f[F_LOOPS_XI] = xi_next
                r_ohm = f[F_R]
                if r_ohm > 0.0:
                    r_old = r_ohm / f[F_C_SCALING]
                    f[F_R_OLD] = r_old
                    if not (math.isfinite(t_on) and math.isfinite(r_old)):
                        continue   # Ψ's table lookup of a NaN: left to Python
                    if loops:
                        raw = _psi_hysteresis(c, psi_tab, t_on, r_old, xi_on)
                    elif c[C_HYST] != 0.0:
                        raw = _psi_hysteresis(c, psi_tab, t_on, r_old, f[F_XI])
                    else:
                        raw = _psi(c, psi_tab, t_on, r_old)
                    last_sk = n[I_LAST_SAMPLE_K]
                    periods = k - last_sk if last_sk >= 0 else 1
                    if periods < 1:
                        periods = 1
                    if c[C_GUARD_ON] != 0.0:
                        prev = f[F_STRESS_RAW]
                        belief = f[F_STRESS]
                        if raw <= belief:
                            est = raw
                        else:
                            change = raw - prev
                            if abs(change) >= c[C_STEP_RATE] * periods:
                                belief += change
                            elif change > 0.0:
                                belief += _pmin(change, c[C_RISE_RATE] * c[C_DT] * periods)
                            est = raw if raw < belief else belief
                    else:
                        est = raw
                    f[F_STRESS] = est
                    f[F_STRESS_RAW] = raw
                    n[I_LAST_SAMPLE_K] = k
                    if not math.isfinite(est):
                        continue
                    f[F_T_PEAK] = _interp_stress(t_peak_tab, int(c[C_TAB_OFF]), int(c[C_NTAB]), c[C_S0], c[C_DS],
                                                 est)
                if loops:
                    f[F_XI] = xi_next
                else:
                    xi_top = _xi_heat(c, t_top, f[F_STRESS])
                    if xi_top < f[F_XI]:
                        f[F_XI] = xi_top
                excess = f[F_STRESS_RAW] - f[F_STRESS]
                if excess > 0.0:
                    xi = f[F_XI]
                    r_t = c[C_DRA_DT] + xi * (c[C_DRM_DT] - c[C_DRA_DT])
                    r_s = c[C_DRA_DS] + xi * (c[C_DRM_DS] - c[C_DRA_DS])
                    guard = r_s / r_t * excess
                else:
                    guard = 0.0
                if guard < f[F_GUARD] - c[C_RELEASE]:
                    guard = f[F_GUARD] - c[C_RELEASE]
                f[F_GUARD] = guard
                f[F_T_REF] = f[F_T_PEAK] - c[C_T_BUFFER] - guard
        elif st == _COOLDOWN and temp - tamb <= c[C_COOL]:
            continue   # cooled to ambient: a transition, the per-row path
        # ---- the duty (ControllerCore._duty / _zero)
        if heating:
            lr, lv = f[F_LAST_R], f[F_LAST_V]
            known = lr > 0.0 and lv > 0.0
            p_w = g * (temp - tamb) + c[C_GAIN] * (f[F_T_REF] - temp) - dist
            if p_w <= 0.0:
                p_w = 0.0
            elif p_w > c[C_PLIM]:
                p_w = c[C_PLIM]
            if not known:
                d = c[C_MIN_DUTY] if p_w > 0.0 else 0.0
            elif p_w <= 0.0:
                d = 0.0
            else:
                d = lr * p_w / (lv * lv)
                if d > 1.0:
                    d = 1.0
            f[F_DUTY_WANTED] = d
            if 0.0 < d < c[C_MIN_DUTY]:
                d = c[C_MIN_DUTY]
            f[F_POWER_CMD] = d * lv * lv / lr if known else 0.0
        else:
            f[F_DUTY_WANTED] = 0.0
            f[F_POWER_CMD] = 0.0
            d = 0.0
        f[F_DUTY_CMD] = d
        t_est = temp
        t_ref = f[F_T_REF]
        # ---- Supervisor.check, the healthy fast path (nothing lost, no runtime figure to judge)
        if sat & 4 or not (c[C_TA_MIN] <= tamb_rec <= c[C_TA_MAX]):
            continue
        if used != 0:
            if sat & 2 or math.isnan(r) or sat & 1 or r > c[C_R_MAX] or r < c[C_R_MIN]:
                continue
            if not (c[C_V_MIN] <= v <= c[C_V_MAX]):
                continue
        if t_est > c[C_T_MAX]:
            continue
        nwin = int(c[C_NWIN])
        if st != _MAINTAIN or math.isnan(r) or math.isnan(t_ref) or math.isnan(t_est):
            w_push[i] = 1
            if st != _MAINTAIN:
                n[I_MAINT] = 0
        else:
            n[I_MAINT] += 1
            if n[I_MAINT] > c[C_SETTLE]:
                w_push[i] = 2
                w_val[i, 0], w_val[i, 1], w_val[i, 2] = r, t_ref, t_est
                w_len, w_head = n[I_W_LEN], n[I_W_HEAD]
                if w_len + 1 >= nwin:
                    # the window after the push, oldest first: the old entries (less the one a full
                    # window drops), then this period's
                    first = 1 if w_len == nwin else 0
                    r0 = win[i, (w_head + first) % nwin, 0] if first < w_len else r
                    if r0 - r > c[C_FALL]:
                        ref_lo = ref_hi = t_ref
                        est_lo = est_hi = t_est
                        for j in range(first, w_len):
                            pos = (w_head + j) % nwin
                            ref_lo = min(ref_lo, win[i, pos, 1])
                            ref_hi = max(ref_hi, win[i, pos, 1])
                            est_lo = min(est_lo, win[i, pos, 2])
                            est_hi = max(est_hi, win[i, pos, 2])
                        if ref_hi - ref_lo <= c[C_STEADY] and est_hi - est_lo <= c[C_STEADY]:
                            continue   # unintended actuation: a fault, the per-row path
        # ---- Supervisor.govern
        period = c[C_PERIOD]
        measured = r > 0.0 and v > 0.0
        e = dapp * v * v / r * period if measured else 0.0
        e_val[i] = e
        n_en = int(c[C_NEN])
        e_len, e_old = n[I_E_LEN], n[I_E_OLDEST]
        if e_len == n_en:
            written = e_old
            e_sum = f[F_E_SUM] - energy[i, e_old]
            n[I_E_OLDEST] = e_old + 1 if e_old + 1 < n_en else 0
        else:
            written = e_len
            e_sum = f[F_E_SUM]
            n[I_E_LEN] = e_len + 1
        e_slot[i] = written
        e_sum += e
        f[F_E_SUM] = e_sum
        if measured:
            f[F_SUP_R] = r
            f[F_SUP_V] = v
            gr, gv = r, v
        else:
            gr, gv = f[F_SUP_R], f[F_SUP_V]
        gov = False
        p_sus = c[C_P_SUS]
        if d <= 0.0 or not (gr > 0.0 and gv > 0.0) or p_sus <= 0.0:
            out = _pmax(d, 0.0)
        else:
            if n[I_E_LEN] == n_en:
                q = n[I_E_OLDEST]
                used_j = e_sum - (e if q == written else energy[i, q])
            else:
                used_j = e_sum - 0.0
            allowed = _pmax(0.0, p_sus * period * n_en - used_j) / (gv * gv / gr * period)
            if allowed < d:
                gov = True
                out = allowed
            else:
                out = d
        new_duty[i] = out
        governor[i] = gov
        n[I_LINK] += 1
        ok[i] = True
        f[F_DUTY_SENT] = out
        # the per-row path's bookkeeping
        cols[i, 0], cols[i, 1], cols[i, 2], cols[i, 3], cols[i, 4], cols[i, 5] = (
            out, r, v, tamb_rec, rec_disp[i], float(used))
        o = obs[i]
        o[0], o[1], o[2], o[3], o[4], o[5] = f[F_TEMP], f[F_T_ON], f[F_T_REF], f[F_T_PEAK], f[F_STRESS], f[F_POWER_CMD]
        o[6], o[7], o[8], o[9], o[10], o[11] = (f[F_C_SCALING], f[F_DUTY_WANTED], f[F_R_OLD], f[F_XI],
                                               f[F_STRESS_RAW], f[F_GUARD])
        state_out[i] = st
    # a board commits when every row of it stepped on the steady path
    for i in range(rows):
        if go[board_of[i]] and not ok[i]:
            go[board_of[i]] = False
    slow = 0
    for i in range(rows):
        mask[i] = False
        if not go[board_of[i]]:
            slow += 1
            continue
        mask[i] = True
        # a finished channel of a board steps with its board, but its host keeps it at 0 (sim/loop.py)
        duty_out[i] = 0.0 if boards_mode and k >= n_periods[i] else new_duty[i]
        last_sample_t_s[i] = t_next
        committed[i] = True
        fs[i] = new_f[i]
        is_[i] = new_i[i]
        gov_last[i] = governor[i]
        if stepped[i]:
            stack_u[i] = su[i]
            stack_xi[i] = sx[i]
            depth[i] = dp[i]
            extreme_u[i] = ex[i]
        nwin = int(cst[i, C_NWIN])
        if w_push[i] == 1:
            is_[i, I_W_LEN] = 0
            is_[i, I_W_HEAD] = 0
        elif w_push[i] == 2:
            w_len, w_head = win_len[i], win_head[i]
            if w_len < nwin:
                pos = (w_head + w_len) % nwin
                is_[i, I_W_LEN] = w_len + 1
            else:
                pos = w_head
                is_[i, I_W_HEAD] = w_head + 1 if w_head + 1 < nwin else 0
            win[i, pos, 0], win[i, pos, 1], win[i, pos, 2] = w_val[i, 0], w_val[i, 1], w_val[i, 2]
        energy[i, e_slot[i]] = e_val[i]
    return slow
