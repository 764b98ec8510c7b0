"""On-disk form of an identification run: DIR/manifest.json plus one file per trial.

A resistance trial file holds the 25 Hz records of one dc_high trial (phase A then phase B) with
the columns of a PeriodRecord: the measured quantities a fit may use, never ground truth. A bridge
trial file holds the de-amplified V_d and V_s of every usable ON sample with one known resistor.

Trial files are .npz (written by the simulated plans) or .h5 daemon recordings (smad.runtime.recorder,
a real-bench run): for those the manifest entry names the recording and the trial's start time
`t0_s` on its clock, and the rows of /periods from t0_s to t0_s + on_s + off_s are the trial.
"""

from __future__ import annotations

import datetime as dt
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

MANIFEST = "manifest.json"
FORMAT = "smad-identify/1"
KINDS = ("resistance", "bridge")

# The 25 Hz columns of a resistance trial (PeriodRecord names, plus the plan's reference duty).
RESISTANCE_COLUMNS = (
    "t_s", "duty_cmd", "duty_applied", "supply_v", "resistance_ohm", "tamb_c", "displacement_mm",
    "samples_used",
)


class IdentifyDataError(ValueError):
    """A data directory is missing, of the wrong kind, or inconsistent."""


@dataclass(frozen=True)
class ResistanceTrial:
    """One dc_high trial: `on_periods` periods of phase A, then phase B, at one stress."""

    set_index: int
    stress_mpa: float          # nominal (the hanging mass on the believed wire, Table 5.4)
    duty: float                # dc_high
    order: int                 # position in the set's randomised sequence
    on_periods: int
    columns: dict[str, np.ndarray]

    def phase_a(self, name: str) -> np.ndarray:
        return self.columns[name][: self.on_periods]


@dataclass(frozen=True)
class BridgeTrial:
    resistor_ohm: float
    vd_v: np.ndarray           # de-amplified V_d of every usable ON sample
    vs_v: np.ndarray           # V_s of the same samples


@dataclass(frozen=True)
class DataSet:
    directory: Path
    manifest: dict[str, Any]

    @property
    def kind(self) -> str:
        return str(self.manifest["kind"])

    @property
    def processing(self) -> dict[str, Any]:
        """The data processor's config in force while the trials were recorded."""
        return dict(self.manifest["processing"])

    @property
    def rates(self) -> dict[str, Any]:
        return dict(self.manifest["rates"])


def now_utc() -> str:
    return dt.datetime.now(dt.UTC).isoformat(timespec="seconds")


def write_manifest(directory: Path, manifest: Mapping[str, Any]) -> Path:
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / MANIFEST
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(manifest, indent=2, default=_json_default) + "\n")
    tmp.replace(path)   # a reader never sees a half-written manifest
    return path


def _json_default(value: Any) -> Any:
    return value.item() if isinstance(value, np.generic) else str(value)


def open_dataset(directory: str | Path, kind: str | None = None) -> DataSet:
    directory = Path(directory)
    path = directory / MANIFEST
    try:
        manifest = json.loads(path.read_text())
    except FileNotFoundError:
        raise IdentifyDataError(f"{directory}: no {MANIFEST}; record one with `smad identify plan`") from None
    except (OSError, ValueError) as exc:
        raise IdentifyDataError(f"{path}: cannot read: {exc}") from None
    if manifest.get("format") != FORMAT:
        raise IdentifyDataError(f"{path}: not an identification manifest (format {manifest.get('format')!r})")
    if kind is not None and manifest.get("kind") != kind:
        raise IdentifyDataError(
            f"{directory}: holds {manifest.get('kind')!r} trials, this fit needs {kind!r} "
            f"(record them with `smad identify plan {kind}`)"
        )
    return DataSet(directory, manifest)


def save_npz(path: Path, arrays: Mapping[str, np.ndarray]) -> None:
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, **{k: np.asarray(v) for k, v in arrays.items()})
    tmp.replace(path)


def _recording_columns(path: Path, t0_s: float, span_s: float) -> dict[str, np.ndarray]:
    from smad.runtime.recorder import read_recording

    periods = read_recording(path).periods
    t = periods["t_s"]
    sel = (t >= t0_s - 1e-9) & (t < t0_s + span_s - 1e-9)
    rows = periods[sel]
    cols = {name: np.asarray(rows[name], dtype=np.float64) for name in RESISTANCE_COLUMNS if name != "duty_cmd"}
    # /periods.duty is what was commanded for the *next* period: shift on the whole table first
    commanded = np.concatenate(([math.nan], np.asarray(periods["duty"], dtype=np.float64)[:-1]))
    cols["duty_cmd"] = commanded[sel]
    return cols


def resistance_trials(data: DataSet) -> list[ResistanceTrial]:
    """Every trial of a resistance data set, grouped by set and in recording order within it."""
    out = []
    for entry in data.manifest["trials"]:
        path = data.directory / entry["file"]
        on_s, off_s = float(entry["on_s"]), float(entry["off_s"])
        if path.suffix == ".h5":
            cols = _recording_columns(path, float(entry["t0_s"]), on_s + off_s)
        else:
            try:
                with np.load(path) as z:
                    cols = {name: np.asarray(z[name], dtype=np.float64) for name in RESISTANCE_COLUMNS}
            except (OSError, KeyError, ValueError) as exc:
                raise IdentifyDataError(f"{path}: cannot read trial: {exc}") from None
        period_s = 1.0 / float(data.rates["pwm_hz"])
        on_periods = round(on_s / period_s)
        if len(cols["t_s"]) < on_periods:
            raise IdentifyDataError(f"{path}: {len(cols['t_s'])} records, phase A alone needs {on_periods}")
        out.append(ResistanceTrial(
            set_index=int(entry["set"]), stress_mpa=float(entry["stress_mpa"]), duty=float(entry["duty"]),
            order=int(entry["order"]), on_periods=on_periods, columns=cols,
        ))
    out.sort(key=lambda tr: (tr.set_index, tr.order))
    return out


def bridge_trials(data: DataSet) -> list[BridgeTrial]:
    out = []
    for entry in data.manifest["trials"]:
        path = data.directory / entry["file"]
        try:
            with np.load(path) as z:
                out.append(BridgeTrial(float(entry["resistor_ohm"]), np.asarray(z["vd_v"], dtype=np.float64),
                                       np.asarray(z["vs_v"], dtype=np.float64)))
        except (OSError, KeyError, ValueError) as exc:
            raise IdentifyDataError(f"{path}: cannot read trial: {exc}") from None
    out.sort(key=lambda tr: tr.resistor_ohm)
    return out


def group_sets(trials: Sequence[ResistanceTrial]) -> list[list[ResistanceTrial]]:
    """Trials split by stress set, in set order."""
    sets: dict[int, list[ResistanceTrial]] = {}
    for tr in trials:
        sets.setdefault(tr.set_index, []).append(tr)
    return [sets[k] for k in sorted(sets)]


__all__ = [
    "FORMAT",
    "KINDS",
    "MANIFEST",
    "RESISTANCE_COLUMNS",
    "BridgeTrial",
    "DataSet",
    "IdentifyDataError",
    "ResistanceTrial",
    "bridge_trials",
    "group_sets",
    "now_utc",
    "open_dataset",
    "resistance_trials",
    "save_npz",
    "write_manifest",
]
