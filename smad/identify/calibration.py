"""The calibration file: a config overlay (processing.* and controller.model.* keys only, so it can be
given to any command with --config) that each fit merges its result into. What each fit did and how
well is kept in the file's leading comment lines, since config files may not carry unknown keys."""

from __future__ import annotations

import copy
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

from smad.config import ConfigError, get, load_config

ALLOWED_TOP = ("processing", "controller")


def read_calibration(path: Path) -> tuple[dict[str, Any], list[str]]:
    """(overlay mapping, header comment lines without '# '). A missing file is empty."""
    if not path.exists():
        return {}, []
    text = path.read_text()
    header = []
    for line in text.splitlines():
        if not line.startswith("#"):
            break
        header.append(line[2:] if line.startswith("# ") else line[1:])
    try:
        data = yaml.safe_load(text) or {}
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML: {exc}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: top level must be a mapping")
    return data, header


def _deep_merge(base: dict[str, Any], new: Mapping[str, Any]) -> None:
    for key, value in new.items():
        if isinstance(value, Mapping) and isinstance(base.get(key), dict):
            _deep_merge(base[key], value)
        else:
            base[key] = copy.deepcopy(value)


def calibration_value(overlay: Mapping[str, Any], dotted: str) -> Any:
    """The value of a dotted key in an overlay, or None if the overlay does not set it."""
    try:
        return get(overlay, dotted)
    except (KeyError, TypeError):
        return None


def update_calibration(path: Path, overlay: Mapping[str, Any], note: str) -> dict[str, Any]:
    """Merge overlay into the calibration file at path (created if missing), append `note` to its
    header, validate the result as a config overlay, and write it atomically. Returns the merged overlay."""
    bad = sorted(set(overlay) - set(ALLOWED_TOP))
    if bad:
        raise ValueError(f"a calibration may only set {ALLOWED_TOP}, got {bad}")
    data, header = read_calibration(path)
    _deep_merge(data, overlay)
    if not header:
        header = ["smad calibration: a config overlay written by `smad identify` (use with --config);",
                  "turn it into the daemon's model with `smad identify apply` (tables + model hash)."]
    header += [line for line in note.splitlines()]
    text = "\n".join(f"# {line}" if line else "#" for line in header) + "\n"
    text += yaml.safe_dump(data, sort_keys=False)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    try:
        load_config([tmp])     # the calibration must be a valid overlay: every key known, in range
    except ConfigError as exc:
        tmp.unlink(missing_ok=True)
        raise ConfigError(f"{path}: the updated calibration is not a valid config overlay: {exc}") from None
    tmp.replace(path)
    return data


__all__ = ["calibration_value", "read_calibration", "update_calibration"]
