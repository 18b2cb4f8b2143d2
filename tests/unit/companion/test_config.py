from pathlib import Path

import pytest

from companion.config import ConfigError
from companion.scenario import load_scenario
from companion.settings import load_settings
from companion.vessel import load_vessel

GOOD_VESSEL = Path("config/vessels/cybership2.toml").read_text()


def write(tmp_path, text, name="x.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_that_the_shipped_configs_load():
    vc = load_vessel("cybership2")
    assert vc.hydrodynamics.Y_vv_kgpm == -36.2823
    assert [a.kind for a in vc.actuator] == ["azimuth", "azimuth", "tunnel"]
    s = load_settings()
    assert s.guidance.d_cr_m > s.guidance.sigma_m


def test_that_an_unknown_key_names_the_file_the_key_and_the_known_keys(tmp_path):
    p = write(tmp_path, GOOD_VESSEL.replace("m_kg = 23.8", "m_kg = 23.8\nmass = 3"))
    with pytest.raises(ConfigError) as e:
        load_vessel(p)
    assert str(p) in str(e.value) and "hydrodynamics.mass" in str(e.value) and "m_kg" in str(e.value)


def test_that_a_missing_key_is_named(tmp_path):
    p = write(tmp_path, GOOD_VESSEL.replace("I_z_kgm2 = 1.76 ", "# gone "))
    with pytest.raises(ConfigError, match=r"hydrodynamics\.I_z_kgm2: expected a value .*missing"):
        load_vessel(p)


def test_that_an_ill_typed_value_says_what_was_expected(tmp_path):
    p = write(tmp_path, GOOD_VESSEL.replace("m_kg = 23.8", 'm_kg = "heavy"'))
    with pytest.raises(ConfigError, match=r"hydrodynamics\.m_kg: expected a finite number, got 'heavy'"):
        load_vessel(p)


def test_that_an_out_of_range_value_gives_the_range_and_unit(tmp_path):
    p = write(tmp_path, GOOD_VESSEL.replace("m_kg = 23.8", "m_kg = -1.0"))
    with pytest.raises(ConfigError, match=r"m_kg: expected a value in \(0, inf\] kg, got -1.0"):
        load_vessel(p)


def test_that_an_array_element_error_names_its_index(tmp_path):
    p = write(tmp_path, GOOD_VESSEL.replace('force_range_n = [-2.0, 2.0]', 'force_range_n = [-2.0, "x"]', 1))
    with pytest.raises(ConfigError, match=r"actuator\[0\]\.force_range_n\[1\]"):
        load_vessel(p)


def test_that_a_literal_choice_lists_the_options(tmp_path):
    p = write(tmp_path, '[guidance]\nqp_backend = "cplex"\n')
    with pytest.raises(ConfigError, match=r"guidance\.qp_backend: expected one of 'daqp', 'quadprog', 'proxsuite'"):
        load_settings(p)


def test_that_a_cross_field_rule_is_reported_with_its_section(tmp_path):
    p = write(tmp_path, "[guidance]\nd_cr_m = 1.0\nsigma_m = 2.0\n")
    with pytest.raises(ConfigError, match=r"guidance: expected guidance: d_cr_m"):
        load_settings(p)


def test_that_invalid_toml_is_an_error_naming_the_file(tmp_path):
    p = write(tmp_path, "name = \n")
    with pytest.raises(ConfigError, match="valid TOML"):
        load_scenario(p)


def test_that_a_controlled_vessel_without_target_is_rejected(tmp_path):
    p = write(tmp_path, 'name = "x"\nduration_s = 10.0\n[[vessel]]\nname = "a"\nposition_m = [0.0, 0.0]\n'
                        'disc_radius_m = 3.5\nhull_radius_m = 2.0\n')
    with pytest.raises(ConfigError, match=r"vessel\[0\]: expected vessel 'a' is controlled and needs target_m"):
        load_scenario(p)


def test_that_every_shipped_scenario_loads():
    paths = sorted(Path("config/scenarios").rglob("*.toml"))
    assert len(paths) >= 2
    for p in paths:
        assert load_scenario(p).vessel
