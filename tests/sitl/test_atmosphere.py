"""Mars atmosphere: NASA Glenn fit, checkpoints of notes/mars-facts.md, config reading."""

import math

import pytest
from numpy.testing import assert_allclose

from sitl.atmosphere import (AtmosphereParams, air_temperature_k, atmosphere, density_function, density_kg_m3, pressure_pa,
                             temperature_k, viscosity_pa_s)
from sitl.config import ConfigError, Section

GLENN = AtmosphereParams()


def _glenn_reference(h):
    """The formulas exactly as written in mars-facts.md (T in deg C, p in kPa)."""
    t_c = -31.0 - 0.000998 * h if h < 7000.0 else -23.4 - 0.00222 * h
    p_kpa = 0.699 * math.exp(-0.00009 * h)
    return t_c, p_kpa, p_kpa / (0.1921 * (t_c + 273.1))


@pytest.mark.parametrize("h", [-50.0, 0.0, 1.0, 500.0, 1000.0, 3000.0, 6999.0, 7000.0,
                               12000.0])
def test_matches_glenn_formulas(h):
    t_c, p_kpa, rho = _glenn_reference(h)
    state = atmosphere(GLENN, h)
    assert_allclose(state.temperature_k, t_c + 273.1, rtol=1e-12)
    assert_allclose(state.pressure_pa, 1000.0 * p_kpa, rtol=1e-12)
    assert_allclose(state.density_kg_m3, rho, rtol=1e-12)
    assert density_kg_m3(GLENN, h) == state.density_kg_m3
    assert_allclose(state.speed_of_sound_m_s,
                    math.sqrt(1.29 * 191.8 * state.temperature_k), rtol=1e-12)


@pytest.mark.parametrize("h, rho", [(0.0, 0.0150), (500.0, 0.0144), (1000.0, 0.0138)])
def test_density_checkpoints_to_stated_digits(h, rho):
    # mars-facts.md gives three significant digits: agree to half a unit in the last.
    assert abs(density_kg_m3(GLENN, h) - rho) <= 0.5e-4


def test_speed_of_sound_near_245():
    assert_allclose(atmosphere(GLENN, 0.0).speed_of_sound_m_s, 245.0, atol=1.0)
    assert_allclose(atmosphere(GLENN, 1000.0).speed_of_sound_m_s, 245.0, atol=1.0)


def test_viscosity_sutherland():
    # mars-facts.md: ~1.23e-5 Pa s; that is at the surface temperature (242.1 K).
    assert_allclose(atmosphere(GLENN, 0.0).viscosity_pa_s, 1.23e-5, rtol=5e-3)
    # Reference point of the law and its closed form elsewhere.
    assert_allclose(viscosity_pa_s(293.15), 1.48e-5, rtol=1e-12)
    t = 210.0
    expected = 1.48e-5 * (t / 293.15) ** 1.5 * (293.15 + 240.0) / (t + 240.0)
    assert_allclose(viscosity_pa_s(t), expected, rtol=1e-12)
    assert_allclose(viscosity_pa_s(t), 1.063e-5, rtol=1e-3)


def test_documented_jump_at_7000_m():
    below, above = temperature_k(7000.0 - 1e-9), temperature_k(7000.0)
    assert_allclose(below - above, 0.954, atol=1e-3)      # the published fit's jump
    # Pressure is one formula on both sides: continuous.
    assert_allclose(pressure_pa(7000.0 - 1e-9), pressure_pa(7000.0), rtol=1e-12)
    jump = density_kg_m3(GLENN, 7000.0) / density_kg_m3(GLENN, 7000.0 - 1e-9) - 1.0
    assert 0.0 < jump < 0.005


def test_constant_mode_is_exact_keeps_glenn_pressure_and_obeys_the_gas_law():
    params = AtmosphereParams(model="constant")
    for h in (0.0, 500.0, 7500.0):
        assert density_kg_m3(params, h) == 0.0137
        state = atmosphere(params, h)
        assert state.density_kg_m3 == 0.0137
        assert state.pressure_pa == atmosphere(GLENN, h).pressure_pa
        # what a flight computer computes from the sensed p and T is the plant's density
        assert state.pressure_pa / (params.gas_constant_j_kg_k * state.temperature_k) == pytest.approx(0.0137, rel=1e-12)
        assert state.temperature_k == air_temperature_k(params, h)
    assert air_temperature_k(GLENN, 500.0) == atmosphere(GLENN, 500.0).temperature_k


def test_from_empty_section_gives_defaults():
    assert AtmosphereParams.from_section(Section({}, source="s.toml",
                                                 prefix="atmosphere")) == GLENN


def test_from_section_reads_fields():
    sec = Section({"model": "constant", "density_kg_m3": 0.02}, source="s.toml",
                  prefix="atmosphere")
    params = AtmosphereParams.from_section(sec)
    assert params.model == "constant" and params.density_kg_m3 == 0.02


@pytest.mark.parametrize("data, field", [
    ({"model": "earth"}, "atmosphere.model"),
    ({"density_kg_m3": 0.0}, "atmosphere.density_kg_m3"),
    ({"density_kg_m3": "thin"}, "atmosphere.density_kg_m3"),
    ({"densty_kg_m3": 0.01}, "atmosphere.densty_kg_m3"),
])
def test_bad_section_names_file_and_field(data, field):
    with pytest.raises(ConfigError, match=rf"^s\.toml: {field}: ") as info:
        AtmosphereParams.from_section(Section(data, source="s.toml", prefix="atmosphere"))
    assert info.value.field == field


@pytest.mark.parametrize("params", [GLENN, AtmosphereParams(model="constant", density_kg_m3=0.0137)])
def test_density_function_is_density(params):
    rho = density_function(params)
    for h in (-100.0, 0.0, 1800.0, 6999.999, 7000.0, 12000.0):
        assert rho(h) == density_kg_m3(params, h)
