from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from smad.config import ConfigError, get, load_config, with_overrides
from smad.control.registry import check_config, controller_names

REQUIRED_KEYS = [
    "plant.wire.length_m", "plant.wire.diameter_m", "plant.convection_h_w_m2c",
    "plant.latent_heat_j_kg", "chain.supply_v", "controller.model.convection_h_w_m2c",
    "controller.k_e", "controller.t_buffer_c",
]


def test_required_keys_exist_with_thesis_defaults(cfg):
    for key in REQUIRED_KEYS:
        get(cfg, key)
    assert get(cfg, "plant.wire.length_m") == pytest.approx(0.283)
    assert get(cfg, "plant.latent_heat_j_kg") == 0.0
    assert get(cfg, "controller.k_e") == 8.0
    # smad's defaults where they differ from the thesis: the minor-loop plant and the controller set up
    # for it (T_buffer 9 C chosen on tuning seed 2, docs/plant-hysteresis.md); the thesis used 5 C
    assert get(cfg, "plant.hysteresis") == "madill-wang"
    assert get(cfg, "controller.psi_branch") == "minor-loops"
    assert get(cfg, "controller.t_buffer_c") == 9.0
    assert get(cfg, "chain.supply_v") == 10.5


def test_unknown_key_in_file_names_file_and_dotted_key(tmp_path):
    f = tmp_path / "bench.yaml"
    f.write_text("plant:\n  wire:\n    lenght_m: 0.29\n")
    with pytest.raises(ConfigError) as exc:
        load_config([f])
    assert str(f) in str(exc.value)
    assert "plant.wire.lenght_m" in str(exc.value)


def test_a_key_given_twice_is_refused_naming_it(tmp_path):
    # YAML would keep the second copy silently: an edit to the first would change nothing
    f = tmp_path / "bench.yaml"
    f.write_text("plant:\n  segments: 3\n  wire:\n    length_m: 0.2\n  segments: 5\n")
    with pytest.raises(ConfigError) as exc:
        load_config([f])
    assert str(f) in str(exc.value)
    assert "'segments' given twice (first on line 2)" in str(exc.value)


def test_shipped_configs_have_no_key_twice():
    for path in sorted(Path("config").glob("*.yaml")):
        load_config([path])


def test_wrong_type_and_range_name_the_key(tmp_path):
    f = tmp_path / "bad.yaml"
    f.write_text("chain:\n  supply_v: twelve\n")
    with pytest.raises(ConfigError, match=r"bad\.yaml.*chain\.supply_v.*expected float"):
        load_config([f])
    f.write_text("plant:\n  wire:\n    diameter_m: 0.254\n")  # mm typed as m
    with pytest.raises(ConfigError, match=r"bad\.yaml.*plant\.wire\.diameter_m.*outside"):
        load_config([f])
    with pytest.raises(ConfigError, match=r"--set controller\.name: 'controller\.name': 'pid' is not one of"):
        check_config(load_config(sets=["controller.name=pid"]))   # the control layer owns the names
    with pytest.raises(ConfigError, match="NaN"):
        load_config(sets=["controller.k_e=nan"])


def test_set_overrides_file_and_merges(tmp_path):
    f = tmp_path / "a.yaml"
    f.write_text("controller:\n  k_e: 4\n  model:\n    convection_h_w_m2c: 120\n")
    cfg = load_config([f], ["controller.k_e=10"])
    assert cfg["controller"]["k_e"] == 10.0
    assert cfg["controller"]["model"]["convection_h_w_m2c"] == 120.0
    # plant and controller model are separate: mismatch is possible
    assert cfg["plant"]["convection_h_w_m2c"] == 131.0


def test_failed_override_changes_nothing(cfg):
    before = json.dumps(cfg, sort_keys=True, default=str)
    with pytest.raises(ConfigError):
        with_overrides(cfg, {"chain.supply_v": -1.0})
    assert json.dumps(cfg, sort_keys=True, default=str) == before


def test_initial_temp_nan_is_allowed_where_default_is_nan(cfg):
    assert math.isnan(cfg["plant"]["initial_temp_c"])
    assert load_config(sets=["plant.initial_temp_c=25"])["plant"]["initial_temp_c"] == 25.0


def test_cli_config_show_json_and_error_exit():
    out = subprocess.run(
        [sys.executable, "-m", "smad.cli", "config", "show", "--json", "--set", "controller.k_e=9"],
        capture_output=True, text=True, check=True,
    )
    assert json.loads(out.stdout)["controller"]["k_e"] == 9.0
    bad = subprocess.run(
        [sys.executable, "-m", "smad.cli", "config", "show", "--set", "chain.supply=1"],
        capture_output=True, text=True,
    )
    assert bad.returncode == 2
    assert "chain.supply" in bad.stderr


@pytest.mark.parametrize("profile", ["serial.yaml", "can.yaml", "can-mock.yaml", "sim.yaml"])
def test_bench_profiles_load(profile):
    from smad.config import DEFAULT_PATH

    cfg = load_config([DEFAULT_PATH.parent / profile])
    assert cfg["board"]["backend"] in {"virtual", "serial", "can"}


def _untyped(profile: str | None, sets: dict | None = None) -> dict:
    """The config as the old untyped loader built it: default.yaml, the profile merged over it, then the
    overrides, as plain YAML values (lists stay lists, ints stay ints)."""
    import copy

    import yaml

    from smad.config import DEFAULT_PATH

    def merge(a: dict, b: dict) -> dict:
        out = copy.deepcopy(a)
        for k, v in b.items():
            out[k] = merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
        return out

    cfg = yaml.safe_load(DEFAULT_PATH.read_text())
    if profile is not None:
        cfg = merge(cfg, yaml.safe_load((DEFAULT_PATH.parent / profile).read_text()) or {})
    for dotted, value in (sets or {}).items():
        node = cfg
        *path, last = dotted.split(".")
        for key in path:
            node = node[key]
        node[last] = value
    return cfg


# Recordings written before the typed config must still match a config loaded now: the hash of the
# typed config is the hash of the same values as the untyped loader held them.
@pytest.mark.parametrize("profile", [None, "serial.yaml", "can.yaml", "can-mock.yaml", "sim.yaml"])
def test_config_hash_is_the_one_of_the_untyped_config(profile):
    from smad.config import DEFAULT_PATH, config_hash

    cfg = load_config([] if profile is None else [DEFAULT_PATH.parent / profile])
    expected = config_hash(_untyped(profile))
    assert config_hash(cfg) == expected
    assert config_hash(cfg.to_dict()) == expected          # a recording's plain copy
    sets = ["controller.k_e=9", "runtime.cpu_affinity=[0,1]", "plant.initial_temp_c=25"]
    values = {"controller.k_e": 9.0, "runtime.cpu_affinity": [0, 1], "plant.initial_temp_c": 25.0}
    assert config_hash(load_config(sets=sets)) == config_hash(_untyped(None, values))
    assert config_hash(with_overrides(load_config(), {"controller.k_e": 9.0, "runtime.cpu_affinity": [0, 1],
                                                       "plant.initial_temp_c": 25.0})) == \
        config_hash(load_config(sets=sets))


def test_typed_access_matches_mapping_access_and_is_frozen(cfg):
    from dataclasses import FrozenInstanceError

    assert cfg.rates.pwm_hz == cfg["rates"]["pwm_hz"] == 25
    assert cfg.controller.model.wire.length_m == get(cfg, "controller.model.wire.length_m")
    assert cfg.processing.polynomial == (50919.2, 368.1, 4.4734)
    with pytest.raises(FrozenInstanceError):
        cfg.rates.pwm_hz = 50
    with pytest.raises(TypeError, match="with_overrides"):
        cfg["rates"]["pwm_hz"] = 50
    assert json.loads(json.dumps(cfg)) == json.loads(json.dumps(cfg.to_dict()))   # old json.dumps(cfg) callers
    import copy
    import pickle

    assert copy.deepcopy(cfg) is cfg
    from smad.config import Config, config_hash

    copied = pickle.loads(pickle.dumps(cfg))                           # the mock board's process gets a copy
    assert isinstance(copied, Config) and config_hash(copied) == config_hash(cfg)


def test_derived_timing_is_computed_once_from_rates(cfg):
    t = cfg.timing
    assert t is cfg.rates.timing
    assert (t.samples_per_period, t.cutoff_samples) == (200, 170)     # 5 kHz / 25 Hz, 6 ms lead = 30 samples
    faster = with_overrides(cfg, {"rates.pwm_hz": 50, "rates.control_lead_ms": 2.0})
    assert (faster.timing.samples_per_period, faster.timing.cutoff_samples) == (100, 90)
    assert cfg.timing.samples_per_period == 200                       # the original did not change


def test_schema_and_defaults_file_list_the_same_keys(tmp_path, monkeypatch):
    import smad.config as config

    broken = tmp_path / "default.yaml"
    text = config.DEFAULT_PATH.read_text()
    broken.write_text(text.replace("  cooldown_s: 20.0\n", ""))
    monkeypatch.setattr(config, "DEFAULT_PATH", broken)
    config._defaults_tree.cache_clear()
    try:
        with pytest.raises(ConfigError, match=r"'trial\.cooldown_s': missing"):
            load_config()
    finally:
        monkeypatch.undo()
        config._defaults_tree.cache_clear()


def test_nested_unknown_key_and_list_length_name_the_key():
    with pytest.raises(ConfigError, match=r"unknown key 'board\.virtual\.sead'"):
        with_overrides(load_config(), {"board.virtual.sead": 1})
    with pytest.raises(ConfigError, match=r"controller\.stress_range_mpa.*2 items"):
        load_config(sets=["controller.stress_range_mpa=[0, 100, 200]"])
    with pytest.raises(ConfigError, match=r"--set controller\.stress_range_mpa.*low < high"):
        load_config(sets=["controller.stress_range_mpa=[300, 100]"])
    with pytest.raises(ConfigError, match=r"controller\.psi_branch.*not one of"):
        load_config(sets=["controller.psi_branch=sideways"])


def test_live_parameter_bounds_are_the_schemas(cfg):
    """The daemon's `set` accepts what load_config accepts: one range per key (smad.config.bounds)."""
    from types import SimpleNamespace

    from smad.config import bounds
    from smad.runtime.service import Runtime

    fake = SimpleNamespace(controllers=[SimpleNamespace()],
                           group=SimpleNamespace(pipelines=[SimpleNamespace(supervisor=SimpleNamespace())]),
                           board=SimpleNamespace(chamber=SimpleNamespace()))
    live = Runtime._live_setters(fake)
    assert set(live) == {"controller.t_buffer_c", "supervisor.wire_temp_max_c", "supervisor.sustained_power_max_w",
                         "environment.chamber.setpoint_c"}
    for key in live:
        assert live[key][:2] == bounds(key), key
    # the winners: a buffer past the ~30 C transformation hysteresis is no priming at all, and a wire
    # limit under 50 C trips at a warm ambient, over 400 C anneals the wire's shape memory away
    assert bounds("controller.t_buffer_c") == (0.0, 30.0)
    assert bounds("supervisor.wire_temp_max_c") == (50.0, 400.0)
    assert bounds("supervisor.sustained_power_max_w") == (0.0, 100.0)
    with pytest.raises(ConfigError, match=r"controller\.t_buffer_c.*outside \[0, 30\] °C"):
        load_config(sets=["controller.t_buffer_c=40"])


def test_controller_names_come_from_the_registry():
    from smad.control.registry import make_controller

    cfg = load_config()
    for name in controller_names():
        check_config(with_overrides(cfg, {"controller.name": name}))
        assert make_controller(cfg, name).name == name
    bad = subprocess.run(
        [sys.executable, "-m", "smad.cli", "config", "show", "--set", "controller.name=pid"],
        capture_output=True, text=True,
    )
    assert bad.returncode == 2 and "controller.name" in bad.stderr and "priming-v2" in bad.stderr
