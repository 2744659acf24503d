import dataclasses
import math

import pytest

from quadlab import Vehicle, VehicleError
from quadlab.units import UnitError, parse_quantity, rad_s_to_rpm, rpm_to_rad_s


def test_thesis_preset_is_table_4_1(thesis_vehicle):
    v = thesis_vehicle
    assert (v.m, v.l, v.Ixx, v.Iyy, v.Izz, v.g) == (1.2, 0.31, 9.8e-3, 9.8e-3, 16.3e-3, 9.81)
    assert (v.b, v.d, v.Jr) == (863.8e-6, 94.18e-6, 95.7e-6)
    assert v.layout == "+"
    assert v.name == "benigno2015"


def test_hover_rotor_speed_by_hand(thesis_vehicle):
    # sqrt(1.2 * 9.81 / (4 * 863.8e-6)) = sqrt(3407.04) = 58.37 rad/s
    assert thesis_vehicle.hover_rotor_speed == pytest.approx(58.370, abs=1e-3)
    assert thesis_vehicle.hover_thrust == pytest.approx(11.772)


def test_replace_works_and_validates(thesis_vehicle):
    v = dataclasses.replace(thesis_vehicle, Iyy=12e-3)
    assert v.Iyy == 12e-3 and v.Ixx == 9.8e-3
    with pytest.raises(VehicleError, match="'m'"):
        dataclasses.replace(thesis_vehicle, m=-1.0)


def test_frozen(thesis_vehicle):
    with pytest.raises(dataclasses.FrozenInstanceError):
        thesis_vehicle.m = 2.0  # type: ignore[misc]


@pytest.mark.parametrize("name", ["m", "l", "Ixx", "Iyy", "Izz", "g", "b", "d"])
@pytest.mark.parametrize("bad", [0.0, -1.0])
def test_non_positive_rejected(thesis_vehicle, name, bad):
    with pytest.raises(VehicleError) as info:
        dataclasses.replace(thesis_vehicle, **{name: bad})
    assert info.value.field == name
    assert f"'{name}'" in str(info.value)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_rejected(thesis_vehicle, bad):
    with pytest.raises(VehicleError, match="finite"):
        dataclasses.replace(thesis_vehicle, Ixx=bad)


def test_triangle_inequality(thesis_vehicle):
    with pytest.raises(VehicleError, match="triangle inequality") as info:
        dataclasses.replace(thesis_vehicle, Izz=25e-3)  # 9.8 + 9.8 < 25
    assert info.value.field == "Izz"
    with pytest.raises(VehicleError, match="triangle"):
        dataclasses.replace(thesis_vehicle, Ixx=30e-3)
    # the boundary (a flat plate) is allowed
    dataclasses.replace(thesis_vehicle, Izz=19.6e-3)


def test_non_number_and_layout(thesis_vehicle):
    with pytest.raises(VehicleError, match="number"):
        dataclasses.replace(thesis_vehicle, m="heavy")
    with pytest.raises(VehicleError, match="layout"):
        dataclasses.replace(thesis_vehicle, layout="H")


def test_cannot_hover(thesis_vehicle):
    with pytest.raises(VehicleError, match="cannot hover"):
        dataclasses.replace(thesis_vehicle, w_max=50.0)


def test_unknown_preset_lists_presets():
    with pytest.raises(VehicleError, match="benigno2015"):
        Vehicle.preset("nope")


def test_crazyflie_units_converted():
    v = Vehicle.preset("crazyflie2")
    # kF = 3.16e-10 N/rpm^2 -> * (60 / 2 pi)^2 N s^2
    assert v.b == pytest.approx(3.16e-10 * (60 / (2 * math.pi)) ** 2, rel=1e-12)
    assert v.w_max == pytest.approx(21702 * 2 * math.pi / 60)
    assert v.layout == "x"


def test_from_toml_roundtrip_with_units(tmp_path):
    f = tmp_path / "mine.toml"
    f.write_text(
        'm = "1200 g"\nl = "31 cm"\nIxx = 9.8e-3\nIyy = "9.8e-3 kg m^2"\nIzz = "16.3e-3 N m s^2"\n'
        'w_max = "10000 rpm"\n'
    )
    v = Vehicle.from_toml(f)
    assert v.m == pytest.approx(1.2) and v.l == pytest.approx(0.31)
    assert v.Izz == pytest.approx(16.3e-3) and v.name == "mine"
    assert v.w_max == pytest.approx(10000 * 2 * math.pi / 60)


def test_from_toml_vehicle_table(tmp_path):
    f = tmp_path / "v.toml"
    f.write_text("[vehicle]\nm = 1.0\nl = 0.2\nIxx = 0.01\nIyy = 0.01\nIzz = 0.015\n")
    assert Vehicle.from_toml(f).m == 1.0


@pytest.mark.parametrize(
    "text, match",
    [
        ("m = 1.0\nl = 0.2\nIxx = 0.01\nIyy = 0.01\nIzz = 0.015\nmass = 3\n", "unknown.*'mass'"),
        ('m = "1 m"\nl = 0.2\nIxx = 0.01\nIyy = 0.01\nIzz = 0.015\n', "'m'.*not a unit of mass"),
        ("m = 1.0\nIxx = 0.01\nIyy = 0.01\nIzz = 0.015\n", "missing.*l"),
        ("m = 1.0\nl = -0.2\nIxx = 0.01\nIyy = 0.01\nIzz = 0.015\n", "'l'.*> 0"),
        ("m = = 1", "not valid TOML"),
        ("m = nan\nl = 0.2\nIxx = 0.01\nIyy = 0.01\nIzz = 0.015\n", "finite"),
    ],
)
def test_bad_files_name_file_and_field(tmp_path, text, match):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(VehicleError, match=match) as info:
        Vehicle.from_toml(f)
    assert str(f) in str(info.value)


def test_missing_file():
    with pytest.raises(VehicleError, match="not found"):
        Vehicle.from_toml("/nonexistent/vehicle.toml")


def test_unit_helpers():
    assert rpm_to_rad_s(60.0) == pytest.approx(2 * math.pi)
    assert rad_s_to_rpm(rpm_to_rad_s(1234.5)) == pytest.approx(1234.5)
    assert parse_quantity("310 mm", "length", "l") == pytest.approx(0.31)
    assert parse_quantity("5 deg", "angle", "a") == pytest.approx(math.radians(5))
    with pytest.raises(UnitError, match="allowed"):
        parse_quantity("3 furlongs", "length", "l")
    with pytest.raises(UnitError):
        parse_quantity(True, "length", "l")
