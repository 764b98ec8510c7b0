from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest

from smad.config import ConfigError, get, load_config, with_overrides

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
    assert get(cfg, "controller.t_buffer_c") == 5.0
    assert get(cfg, "chain.supply_v") == 10.5


def test_unknown_key_in_file_names_file_and_dotted_key(tmp_path):
    f = tmp_path / "bench.yaml"
    f.write_text("plant:\n  wire:\n    lenght_m: 0.29\n")
    with pytest.raises(ConfigError) as exc:
        load_config([f])
    assert str(f) in str(exc.value)
    assert "plant.wire.lenght_m" in str(exc.value)


def test_wrong_type_and_range_name_the_key(tmp_path):
    f = tmp_path / "bad.yaml"
    f.write_text("chain:\n  supply_v: twelve\n")
    with pytest.raises(ConfigError, match=r"bad\.yaml.*chain\.supply_v.*expected float"):
        load_config([f])
    f.write_text("plant:\n  wire:\n    diameter_m: 0.254\n")  # mm typed as m
    with pytest.raises(ConfigError, match=r"bad\.yaml.*plant\.wire\.diameter_m.*outside"):
        load_config([f])
    with pytest.raises(ConfigError, match=r"controller\.name"):
        load_config(sets=["controller.name=pid"])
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
