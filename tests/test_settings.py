"""Bad settings raise errors that name the field, the value and the allowed range."""

import math

import pytest

from traction.model import ModelParams
from traction.plant.sim.settings import DriverSettings, PlantSettings, TissueSettings, preset
from traction.settings import SettingsError, from_mapping, load_toml, override, to_dict


@pytest.mark.parametrize(
    "field,value,match",
    [
        ("ks_N_per_mm", -1.0, r"ModelParams\.ks_N_per_mm = -1\.0 is out of range; allowed: > 0"),
        ("kt_N_per_mm", 0.0, r"ModelParams\.kt_N_per_mm"),
        ("l2_mm", math.nan, r"ModelParams\.l2_mm is NaN"),
        ("ct_N_s_per_mm", math.inf, r"ModelParams\.ct_N_s_per_mm = inf is not finite"),
        ("theta_deg", 75.0, r"ModelParams\.theta_deg = 75\.0 is outside the jaw's range"),
        ("theta_deg", -1.0, r"theta_deg"),
        ("l3_mm", "ten", r"ModelParams\.l3_mm = 'ten' must be a number"),
    ],
)
def test_bad_model_params_name_the_field(field, value, match):
    with pytest.raises(SettingsError, match=match):
        ModelParams(**{field: value})


def test_linkage_must_keep_G_increasing():
    with pytest.raises(SettingsError, match="alpha0_deg \\+ theta_max_deg"):
        ModelParams(alpha0_deg=40.0)


def test_plant_settings_checks():
    with pytest.raises(SettingsError, match="whole multiple"):
        PlantSettings(period_s=0.0105)
    with pytest.raises(SettingsError, match="internal_step_s"):
        PlantSettings(internal_step_s=0.002)
    with pytest.raises(SettingsError, match="travel range"):
        DriverSettings(travel_min_mm=1.0)
    with pytest.raises(SettingsError, match="TissueSettings.law"):
        TissueSettings(law="jelly")
    with pytest.raises(SettingsError, match="unknown plant preset"):
        preset("pork")


def test_override_nested_and_unknown_keys(tmp_path):
    s = override(preset("bench"), {"forceps": {"theta_deg": 50}, "camera": {"latency_s": 0.1}})
    assert s.forceps.theta_deg == 50.0 and s.camera.latency_s == 0.1
    with pytest.raises(SettingsError, match=r"plant\.camera: unknown setting\(s\) \['fps'\]"):
        override(preset("bench"), {"camera": {"fps": 60}}, "plant")
    with pytest.raises(SettingsError, match=r"plant\.forceps: ModelParams\.ks_N_per_mm"):
        override(preset("bench"), {"forceps": {"ks_N_per_mm": -2}}, "plant")
    toml = tmp_path / "p.toml"
    toml.write_text('[tissue]\nslip_F0_N = "inf"\nk0_N_per_mm = 0.5\n')
    t = from_mapping(PlantSettings, load_toml(toml))
    assert t.tissue.k0_N_per_mm == 0.5 and math.isinf(t.tissue.slip_F0_N)
    toml.write_text("[tissue\n")
    with pytest.raises(SettingsError, match="not valid TOML"):
        load_toml(toml)


def test_settings_round_trip_through_plain_data():
    for name in ("bench", "chicken", "beef"):
        s = preset(name)
        data = to_dict(s)
        assert from_mapping(PlantSettings, data) == s


@pytest.mark.parametrize(
    "table,key,value",
    [
        ("camera", "drop_prob", 1.5),
        ("gauge", "noise_N", -1.0),
        ("camera", "latency_s", "fast"),
        ("encoder", "resolution_mm", -0.1),
        ("reference", "enabled", "no"),
        ("departures", "series_compliance", "no"),
    ],
)
def test_every_plant_table_checks_its_ranges_and_types(table, key, value):
    """Issue 15, item 14: the sensor tables declared ranges and never checked them."""
    with pytest.raises(SettingsError, match=key):
        override(preset("bench"), {table: {key: value}}, "plant")
