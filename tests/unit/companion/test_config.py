from pathlib import Path

import pytest

from companion import config
from companion.config import CONFIG_DIR, ConfigError
from companion.scenario import load_scenario
from companion.settings import load_settings
from companion.vessel import load_vessel

GOOD_VESSEL = (CONFIG_DIR / "vessels" / "cybership2.toml").read_text()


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
    with pytest.raises(ConfigError, match=r"guidance\.qp_backend: expected one of 'planar', 'daqp', 'quadprog', 'proxsuite'"):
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
    paths = sorted((CONFIG_DIR / "scenarios").rglob("*.toml"))
    assert len(paths) >= 2
    for p in paths:
        assert load_scenario(p).vessel


def test_that_the_default_config_is_the_checkouts_when_not_installed():
    # The repository's config/ here; an installed package's companion/defaults/ (tests/integration/test_install.py).
    assert (CONFIG_DIR / "companion.toml").samefile(Path(__file__).resolve().parents[3] / "config" / "companion.toml")


def test_that_a_readme_config_path_is_found_from_any_working_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert load_scenario("config/scenarios/paper_case1.toml").name
    assert config.resolve("config/scenarios/paper_case1.toml") == CONFIG_DIR / "scenarios" / "paper_case1.toml"
    (tmp_path / "config").mkdir()
    write(tmp_path / "config", 'name = "mine"', name="x.toml")
    assert config.resolve("config/x.toml") == Path("config/x.toml")  # the user's own file wins
    assert config.resolve("config/nope.toml") == Path("config/nope.toml")  # and an error names what was typed


@pytest.mark.parametrize("content, expected", [
    (b'name = "x"\n# \xff\xfe latin-1 \xe9\n', r"expected UTF-8 text \(byte 0xff at offset 13\)"),
    (b"name = \n", r"expected valid TOML"),
    (b"[[vessel]\n", r"expected valid TOML"),
])
def test_that_unreadable_files_are_one_config_error_naming_the_file(tmp_path, content, expected):
    p = tmp_path / "bad.toml"
    p.write_bytes(content)
    with pytest.raises(ConfigError, match=expected) as e:
        load_scenario(p)
    assert str(e.value).startswith(str(p))


def test_that_a_missing_file_or_a_directory_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match=r"nope\.toml: <top level>: expected an existing TOML file"):
        load_scenario(tmp_path / "nope.toml")
    with pytest.raises(ConfigError, match="not a directory"):
        load_settings(tmp_path)


def test_that_the_type_hints_are_read_once_per_class_and_are_get_type_hints():
    import dataclasses
    import typing
    from companion.scenario import Scenario
    from companion.settings import CompanionSettings
    from companion.vessel import VesselConfig
    seen = []

    def walk(cls):
        if cls in seen:
            return
        seen.append(cls)
        for hint in typing.get_type_hints(cls).values():
            for t in (hint, *typing.get_args(hint)):
                if dataclasses.is_dataclass(t):
                    walk(t)
    for cls in (CompanionSettings, VesselConfig, Scenario):
        walk(cls)
    assert len(seen) > 5
    for cls in seen:
        assert config._type_hints(cls) == typing.get_type_hints(cls), cls
        assert config._type_hints(cls) is config._type_hints(cls)    # kept
    load_settings(), load_vessel("cybership2")                       # and loading still validates as before
