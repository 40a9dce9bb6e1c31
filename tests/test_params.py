"""Robot parameters: fixtures, YAML round trip, ARIA .p import, overlays and error messages."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from p3dx.params import (
    BUILTIN_SUBTYPES,
    ParamsError,
    RobotParams,
    UnknownRobotError,
    builtin_params,
    format_params_yaml,
    load_params,
    params_to_yaml,
)
from p3dx.paths import fixture

# PROTOCOL.md 6.2, in the table's own units (mm, mm, degrees).
SONAR_TABLE_MM_DEG = [
    (69, 136, 90), (114, 119, 50), (148, 78, 30), (166, 27, 10),
    (166, -27, -10), (148, -78, -30), (114, -119, -50), (69, -136, -90),
    (-157, -136, -90), (-203, -119, -130), (-237, -78, -150), (-255, -27, -170),
    (-255, 27, 170), (-237, 78, 150), (-203, 119, 130), (-157, 136, 90),
]  # fmt: skip
PAPER_THETA = (0.24089, 0.2424, -0.00093603, 0.99629, -0.0037256, 1.0915)
TEST_P = fixture("params", "test-robot.p")


def line_of(text: str, start: str) -> int:
    """1-based number of the first line of `text` that starts with `start`."""
    for number, line in enumerate(text.splitlines(), start=1):
        if line.startswith(start):
            return number
    raise AssertionError(f"no line starts with {start!r}")


def fixture_text(subtype: str = "p3dx-sh") -> str:
    return fixture("params", f"{subtype}.yaml").read_text()


def write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def error_of(path: Path, base: RobotParams | None = None) -> ParamsError:
    with pytest.raises(ParamsError) as caught:
        load_params(path, base=base)
    return caught.value


# ---- fixtures


@pytest.mark.parametrize("subtype, dist_conv", [("p3dx-sh", 1.0), ("p3dx", 0.485)])
def test_builtin_fixture_has_the_documented_values(subtype: str, dist_conv: float) -> None:
    p = builtin_params(subtype)
    assert (p.model, p.robot_class, p.subtype) == (subtype, "Pioneer", subtype)
    assert p.dist_conv_factor == dist_conv
    assert p.angle_conv_factor == 2 * math.pi / 4096
    assert (p.vel_conv_factor, p.range_conv_factor) == (1.0, 1.0)
    assert (p.diff_conv_factor, p.vel2_divisor, p.gyro_scaler) == (0.0056, 20.0, 1.626)
    assert (p.radius_m, p.diagonal_m, p.width_m, p.length_m) == (0.25, 0.12, 0.425, 0.511)
    assert (p.length_front_m, p.length_rear_m) == (0.210, 0.301)
    assert p.max_velocity_mps == 2.2
    assert math.degrees(p.max_rot_velocity_radps) == pytest.approx(500)
    assert (p.trans_vel_top_mps, p.trans_vel_max_mps, p.trans_accel_top_mps2) == (1.2, 1.2, 2.0)
    for value in (p.rot_vel_top_radps, p.rot_vel_max_radps, p.rot_accel_top_radps2):
        assert math.degrees(value) == pytest.approx(300)
    assert (p.trans_accel_mps2, p.trans_decel_mps2) == (0.3, 0.3)
    assert math.degrees(p.rot_accel_radps2) == pytest.approx(100)
    assert math.degrees(p.rot_decel_radps2) == pytest.approx(100)
    assert (p.sip_cycle_s, p.watchdog_s, p.switch_to_baud) == (0.1, 2.0, 38400)
    assert (p.sonar_cycle_s, p.sonar_max_range_m) == (0.04, 5.0)
    assert 10.0 < p.low_battery_v < 13.0
    assert len(p.sonar_poses) == 16
    for (x, y, th), (x_mm, y_mm, th_deg) in zip(p.sonar_poses, SONAR_TABLE_MM_DEG, strict=True):
        assert (x * 1000, y * 1000, math.degrees(th)) == pytest.approx((x_mm, y_mm, th_deg))
    assert p.theta == PAPER_THETA
    assert p.a_m == 0.2
    assert p.theta_std is None
    assert p.half_axle_m == pytest.approx(0.178571, rel=1e-5)


def test_p3dx_differs_from_p3dx_sh_only_in_identity_and_dist_conv() -> None:
    sh, old = builtin_params("p3dx-sh"), builtin_params("p3dx")
    assert old == sh.replace(model="p3dx", subtype="p3dx", dist_conv_factor=0.485)


def test_every_fixture_line_with_a_value_has_a_comment() -> None:
    for subtype in BUILTIN_SUBTYPES:
        for line in fixture_text(subtype).splitlines():
            if line and not line.startswith("#"):
                assert "  # " in line, f"{subtype}.yaml: no comment on {line!r}"


def test_builtin_is_case_insensitive_and_unknown_lists_the_known() -> None:
    assert builtin_params("P3DX-SH") == builtin_params("p3dx-sh")
    with pytest.raises(UnknownRobotError) as caught:
        builtin_params("p3at")
    assert isinstance(caught.value, LookupError)
    assert "p3at" in str(caught.value)
    assert "p3dx, p3dx-sh" in str(caught.value)


# ---- conversions


SH = builtin_params("p3dx-sh")
OLD = builtin_params("p3dx")
FROM_P = load_params(TEST_P)


def test_conversions_use_the_factors() -> None:
    assert OLD.m_to_pos_units(1.0) == round(1000 / 0.485)
    assert OLD.pos_units_to_m(2062) == pytest.approx(1.00007)
    assert SH.rad_to_heading_units(2 * math.pi) == 4096
    # ARIA's rounded 0.00153 counts a turn as 4107 units, not 4096.
    assert FROM_P.rad_to_heading_units(2 * math.pi) == 4107
    assert FROM_P.range_units_to_m(1000) == pytest.approx(0.5)
    # ARIA: ω = (R − L) / 2 × DiffConvFactor with wheel speeds in mm/s.
    v, omega = SH.body_velocity(0.1, 0.3)
    assert v == pytest.approx(0.2)
    assert omega == pytest.approx((300 - 100) / 2 * 0.0056)


@pytest.mark.parametrize("params", [SH, OLD, FROM_P], ids=["p3dx-sh", "p3dx", "test-robot.p"])
@given(units=st.integers(-40000, 40000))
def test_unit_maps_invert_on_units(params: RobotParams, units: int) -> None:
    assert params.m_to_pos_units(params.pos_units_to_m(units)) == units
    assert params.rad_to_heading_units(params.heading_units_to_rad(units)) == units
    assert params.mps_to_vel_units(params.vel_units_to_mps(units)) == units
    assert params.m_to_range_units(params.range_units_to_m(units)) == units


@pytest.mark.parametrize("params", [SH, OLD], ids=["p3dx-sh", "p3dx"])
@given(metres=st.floats(-10, 10))
def test_unit_maps_round_to_the_nearest_unit(params: RobotParams, metres: float) -> None:
    back = params.pos_units_to_m(params.m_to_pos_units(metres))
    assert abs(back - metres) <= params.dist_conv_factor / 2000 + 1e-12
    heading = params.heading_units_to_rad(params.rad_to_heading_units(metres))
    assert abs(heading - metres) <= params.angle_conv_factor / 2 + 1e-12


@given(v=st.floats(-2, 2), omega=st.floats(-6, 6))
def test_wheel_speeds_and_body_velocity_are_inverse(v: float, omega: float) -> None:
    left, right = SH.wheel_speeds_mps(v, omega)
    assert right - left == pytest.approx(2 * omega * SH.half_axle_m, abs=1e-12)
    assert SH.body_velocity(left, right) == pytest.approx((v, omega), abs=1e-12)


# ---- construction checks and normalisation


def test_construction_normalises_sequences_and_numbers() -> None:
    p = SH.replace(theta=np.array(PAPER_THETA), sonar_poses=[[1, 2, 0]], theta_std=[0] * 6)
    assert p.theta == PAPER_THETA and isinstance(p.theta, tuple)
    assert p.sonar_poses == ((1.0, 2.0, 0.0),)
    assert all(type(x) is float for x in p.sonar_poses[0] + p.theta_std)  # type: ignore[operator]
    hash(p)


@pytest.mark.parametrize(
    "changes, key, expected",
    [
        ({"theta": (-0.1, *PAPER_THETA[1:])}, "theta[0]", "theta1 > 0"),
        ({"theta": PAPER_THETA[:5]}, "theta", "expected a list of 6 numbers, got 5"),
        ({"sonar_poses": [(0, 0)]}, "sonar_poses[0]", "expected [x_m, y_m, th_rad]"),
        ({"sonar_poses": [(0, 0, "x")]}, "sonar_poses[0][2]", "expected a number"),
        ({"radius_m": 0.0}, "radius_m", "expected a positive number, got 0"),
        ({"dist_conv_factor": True}, "dist_conv_factor", "got a boolean"),
        ({"sip_cycle_s": 0.3}, "sip_cycle_s", "<= 0.255"),
        ({"switch_to_baud": 12345}, "switch_to_baud", "38400"),
        ({"model": " "}, "model", "non-empty string"),
        ({"theta_std": (0, 0, -1, 0, 0, 0)}, "theta_std[2]", ">= 0"),
        ({"trans_vel_max_mps": 1.5}, "trans_vel_max_mps", "at most trans_vel_top_mps 1.2"),
        ({"max_velocity_mps": math.inf}, "max_velocity_mps", "positive number"),
    ],
)
def test_bad_values_are_refused_on_construction(changes: dict, key: str, expected: str) -> None:
    with pytest.raises(ParamsError) as caught:
        SH.replace(**changes)
    assert caught.value.key == key
    assert expected in str(caught.value)


# ---- YAML round trip


def test_builtin_round_trips_through_yaml(tmp_path: Path) -> None:
    for subtype in BUILTIN_SUBTYPES:
        path = tmp_path / f"copy-{subtype}.yaml"
        params_to_yaml(builtin_params(subtype), path, extra_comment="a copy\nfor the test")
        assert path.read_text().startswith("# a copy\n# for the test\n")
        assert load_params(path) == builtin_params(subtype)


finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)
positive = st.floats(1e-9, 1e6, allow_nan=False, allow_infinity=False)
gain = st.floats(1e-9, 1e3)


@settings(max_examples=60, deadline=None)
@given(
    model=st.text(min_size=1, max_size=12).filter(str.strip),
    dist_conv=positive,
    theta=st.tuples(gain, gain, finite, gain, finite, gain),
    theta_std=st.none() | st.tuples(*[st.floats(0, 1e3)] * 6),
    poses=st.lists(st.tuples(finite, finite, finite), max_size=4),
    a_m=positive,
)
def test_yaml_round_trip_keeps_every_value(
    tmp_path_factory: pytest.TempPathFactory,
    model: str,
    dist_conv: float,
    theta: tuple,
    theta_std: tuple | None,
    poses: list,
    a_m: float,
) -> None:
    params = SH.replace(
        model=model,
        dist_conv_factor=dist_conv,
        theta=theta,
        theta_std=theta_std,
        sonar_poses=poses,
        a_m=a_m,
    )
    path = tmp_path_factory.mktemp("roundtrip") / "robot.yaml"
    params_to_yaml(params, path)
    assert load_params(path) == params


def test_yaml_reads_exponents_without_a_dot(tmp_path: Path) -> None:
    path = write(tmp_path, "r.yaml", "subtype: p3dx\ntheta_std: [1e-5, 2E-3, 0, 1, 2, 3e+2]\n")
    assert load_params(path).theta_std == (1e-5, 2e-3, 0.0, 1.0, 2.0, 300.0)


# ---- partial YAML overlays


def test_partial_yaml_overlays_the_builtin_of_its_subtype(tmp_path: Path) -> None:
    theta = (0.3, 0.25, 0.0, 1.0, 0.0, 1.1)
    path = write(tmp_path, "r.yaml", f"subtype: p3dx\ntheta: {list(theta)}\n")
    assert load_params(path) == OLD.replace(theta=theta)


def test_partial_yaml_uses_the_model_key_without_subtype(tmp_path: Path) -> None:
    path = write(tmp_path, "r.yaml", "model: p3dx\nwatchdog_s: 1.0\n")
    assert load_params(path) == OLD.replace(watchdog_s=1.0)


def test_partial_yaml_overlays_an_explicit_base_first(tmp_path: Path) -> None:
    path = write(tmp_path, "r.yaml", "subtype: p3dx-sh\nmodel: robot-7\na_m: 0.15\n")
    assert load_params(path, base=OLD) == OLD.replace(subtype="p3dx-sh", model="robot-7", a_m=0.15)


def test_full_yaml_ignores_the_base(tmp_path: Path) -> None:
    path = write(tmp_path, "full.yaml", fixture_text("p3dx"))
    assert load_params(path, base=SH) == OLD


def test_partial_yaml_without_a_known_subtype_is_an_error(tmp_path: Path) -> None:
    error = error_of(write(tmp_path, "r.yaml", "a_m: 0.1\n"))
    assert str(error).startswith(f"{tmp_path / 'r.yaml'}: a partial file (no ")
    assert "needs a subtype key" in str(error)
    text = "a_m: 0.1\nsubtype: p3at\n"
    error = error_of(write(tmp_path, "r.yaml", text))
    assert (error.key, error.line) == ("subtype", 2)
    assert "p3dx, p3dx-sh" in str(error)


# ---- ARIA .p files


def test_p_file_converts_units_and_overlays_its_subclass() -> None:
    p = FROM_P
    assert (p.model, p.robot_class, p.subtype) == ("test-robot", "Pioneer", "p3dx-sh")
    assert p.angle_conv_factor == 0.00153  # kept as printed, not "corrected" to 2π/4096
    assert (p.dist_conv_factor, p.range_conv_factor, p.diff_conv_factor) == (0.98, 0.5, 0.0057)
    assert (p.radius_m, p.diagonal_m, p.width_m, p.length_m) == pytest.approx(
        (0.260, 0.1255, 0.430, 0.520)
    )
    assert p.length_front_m == pytest.approx(0.520 / 2)  # RobotLengthFront 0 = half the length
    assert p.length_rear_m == pytest.approx(0.300)
    assert p.max_velocity_mps == pytest.approx(1.8)
    assert p.max_rot_velocity_radps == pytest.approx(math.radians(400))
    assert p.trans_vel_max_mps == pytest.approx(0.9)
    assert p.trans_accel_mps2 == pytest.approx(0.25)
    assert p.rot_accel_radps2 == pytest.approx(math.radians(80))
    assert p.switch_to_baud == 57600
    # 0 = "use the robot's config": the built-in values stay.
    assert p.rot_vel_max_radps == SH.rot_vel_max_radps
    assert p.trans_decel_mps2 == SH.trans_decel_mps2
    assert p.rot_decel_radps2 == SH.rot_decel_radps2
    # Keys a .p file cannot set come from the base.
    assert (p.trans_vel_top_mps, p.sip_cycle_s, p.theta) == (1.2, 0.1, PAPER_THETA)
    assert len(p.sonar_poses) == 8
    assert p.sonar_poses[1] == pytest.approx((0.115, 0.120, math.radians(45)))
    assert p.sonar_poses[5] == pytest.approx((0.150, -0.080, math.radians(-30)))  # MTX fields
    assert p.sonar_poses[7] == pytest.approx((-0.1605, -0.140, -math.pi))


def test_p_file_without_subclass_uses_the_file_stem_and_bracket_sections(tmp_path: Path) -> None:
    text = "[General settings]\nRobotRadius 300 ; mm\n[Conversion factors]\nVel2Divisor 10\n"
    p = load_params(write(tmp_path, "p3dx.p", text))
    assert p == OLD.replace(radius_m=0.3, vel2_divisor=10.0)


def test_p_file_of_an_accessory_variant_starts_from_its_family(tmp_path: Path) -> None:
    path = write(tmp_path, "lms.p", "Subclass p3dx-sh-lms1xx\nLaserType lms1XX\n")
    assert load_params(path) == SH.replace(model="lms", subtype="p3dx-sh-lms1xx")


def test_p_file_with_nothing_naming_a_builtin_is_an_error(tmp_path: Path) -> None:
    error = error_of(write(tmp_path, "mine.p", "RobotRadius 250\n"))
    assert (error.key, error.line) == (None, None)
    assert "'mine'" in str(error) and "Subclass" in str(error) and "p3dx, p3dx-sh" in str(error)


def test_p_file_overlays_an_explicit_base(tmp_path: Path) -> None:
    # ARIA reads <subtype>.p, then <name>.p on top.
    path = write(tmp_path, "robot-7.p", "Section Movement control parameters\nRotVelMax 120\n")
    p = load_params(path, base=FROM_P)
    assert p == FROM_P.replace(model="robot-7", rot_vel_max_radps=math.radians(120))


P_ERRORS = [
    # (file text, ARIA key or None, line, text expected in the message)
    ("Section General settings\nDistConvFactor abc\n", "DistConvFactor", 2, "expected a number"),
    ("Subclass p3dx\nRobotRadius -250 ; mm\n", "RobotRadius", 2, "positive number, got -250"),
    ("Subclass p3dx\nTransVelMax -1\n", "TransVelMax", 2, ">= 0 (0 = keep)"),
    ("Subclass p3dx\nDistConvFactor 0\n", "DistConvFactor", 2, "positive number, got 0"),
    ("Subclass p3dx\nRobotWidth\n", "RobotWidth", 2, "expected one value, got nothing"),
    ("Subclass p3dx\nVel2Divisor 20 30\n", "Vel2Divisor", 2, "expected one value, got '20 30'"),
    ("Subclass p3dx\nSwitchToBaudRate 1234\n", "SwitchToBaudRate", 2, "38400"),
    ("Subclass p3dx\n= 3\n", None, 2, "expected 'Key value'"),
    ("Subclass p3dx\n[General settings\n", None, 2, "section header"),
    ("Subclass p3dx\nSonarUnit 0 69 136\n", "SonarUnit", 2, "SonarUnit N x_mm y_mm th_deg"),
    ("Subclass p3dx\nSonarUnit 0 69 x 90\n", "SonarUnit", 2, "expected a number, got 'x'"),
    ("Subclass p3dx\nSonarUnit 0 1 2 3\nSonarUnit 0 1 2 3\n", "SonarUnit", 3, "first at line 2"),
    ("Subclass p3dx\nSonarUnit 0 1 2 3\nSonarUnit 2 1 2 3\n", "SonarUnit", 3, "1 is missing"),
    ("Subclass p3dx\nSonarNum 8\n", "SonarNum", 2, "expected 16"),
    ("Subclass p3dx\nSonarNum 2\nSonarUnit 0 1 2 3\n", "SonarNum", 2, "expected 1"),
    ("Subclass p3dx\nRobotRadius 250\nRobotRadius 260\n", "RobotRadius", 3, "first at line 2"),
    ("Subclass p3at\n", "Subclass", 1, "known subtypes: p3dx, p3dx-sh"),
]


def test_p_file_working_max_above_the_emulated_top_raises_the_top(tmp_path: Path) -> None:
    # A real robot's .p may allow more than our nominal FLASH Top values: keep the file's.
    path = tmp_path / "fast.p"
    path.write_text("Subclass p3dx\nTransVelMax 1500\nRotVelMax 400\n")
    params = load_params(path)
    assert params.trans_vel_max_mps == pytest.approx(1.5)
    assert params.trans_vel_top_mps == pytest.approx(1.5)
    assert params.rot_vel_top_radps == pytest.approx(math.radians(400))


@pytest.mark.parametrize("text, key, line, expected", P_ERRORS)
def test_bad_p_file_names_file_key_and_line(
    tmp_path: Path, text: str, key: str | None, line: int, expected: str
) -> None:
    error = error_of(write(tmp_path, "robot.p", text))
    assert (error.key, error.line) == (key, line)
    assert str(error).startswith(f"{tmp_path / 'robot.p'}:{line}: ")
    assert expected in str(error)


def test_p_file_ignores_aria_keys_it_does_not_use(tmp_path: Path) -> None:
    text = (
        "ConfigVersion 2.0\nSubclass p3dx\nSection Laser parameters\nLaserIgnore   ; empty value\n"
        "LaserType lms2xx\nIRUnit 0 1 2 3 4\nMaxLatVelocity 0\n"
        ";  IRUnit <IR Number> <x position, mm> <y\n position, mm>\n"
    )
    assert load_params(write(tmp_path, "robot.p", text)) == OLD.replace(model="robot")


# ---- bad YAML files


def replaced_fixture(tmp_path: Path, start: str, new_line: str) -> tuple[Path, int]:
    """The p3dx-sh fixture with the line starting with `start` replaced; (path, that line)."""
    lines = fixture_text().splitlines()
    number = line_of(fixture_text(), start)
    lines[number - 1] = new_line
    return write(tmp_path, "robot.yaml", "\n".join(lines) + "\n"), number


@pytest.mark.parametrize(
    "start, new_line, key, expected",
    [
        ("dist_conv_factor:", "dist_conv_factr: 1.0", "dist_conv_factr", "mean 'dist_conv_factor'"),
        ("radius_m:", "radius_m: big", "radius_m", "expected a positive number, got 'big'"),
        ("width_m:", "width_m: -0.4  # negative", "width_m", "positive number, got -0.4"),
        ("switch_to_baud:", "switch_to_baud: 38400.5", "switch_to_baud", "(0 = do not switch)"),
        ("model:", "model: [a, b]", "model", "expected a non-empty string, got a list of 2"),
        ("trans_vel_max_mps:", "trans_vel_max_mps: 1.3", "trans_vel_max_mps", "at most"),
    ],
)  # fmt: skip
def test_bad_yaml_names_file_key_and_line(
    tmp_path: Path, start: str, new_line: str, key: str, expected: str
) -> None:
    path, line = replaced_fixture(tmp_path, start, new_line)
    error = error_of(path)
    assert (error.key, error.line) == (key, line)
    assert str(error) == f"{path}:{line}: {key}: {error.problem}"
    assert expected in error.problem


@pytest.mark.parametrize(
    "text, key, line, expected",
    [
        ("subtype: p3dx\ntheta: [1, 2, 3, 4, 5]\n", "theta", 2, "list of 6 numbers, got 5"),
        ("subtype: p3dx\n\ntheta: 0.5\n", "theta", 3, "list of 6 numbers, got 0.5"),
        ("subtype: p3dx\na_m: 0.2\nwatchdog_s: 1\na_m: 0.3\n", "a_m", 4, "first at line 2"),
        ("subtype: p3dx\nsonar_poses: {a: 1}\n", "sonar_poses", 2, "got a mapping"),
        ("subtype: p3dx\ntheta_std: [1, 2]\n", "theta_std", 2, "list of 6 numbers, got 2"),
        ("subtype: p3dx\n? [a, b]\n: 1\n", None, 2, "expected a parameter name as key"),
    ],
)
def test_bad_partial_yaml_names_file_key_and_line(
    tmp_path: Path, text: str, key: str | None, line: int, expected: str
) -> None:
    path = write(tmp_path, "robot.yaml", text)
    error = error_of(path)
    assert (error.key, error.line) == (key, line)
    shown_key = "" if key is None else f"{key}: "
    assert str(error) == f"{path}:{line}: {shown_key}{error.problem}"
    assert expected in error.problem


def test_bad_element_is_located_on_its_own_line(tmp_path: Path) -> None:
    path, _ = replaced_fixture(tmp_path, "  - [0.148, 0.078", "  - [0.148, 0.078]")
    error = error_of(path)
    assert error.key == "sonar_poses[2]"
    assert error.line == line_of(path.read_text(), "  - [0.148, 0.078]")
    path, _ = replaced_fixture(tmp_path, "  - 0.99629", "  - -1.0  # theta4")
    error = error_of(path)
    assert (error.key, error.line) == ("theta[3]", line_of(path.read_text(), "  - -1.0"))
    assert "theta4 > 0" in str(error)


def test_unknown_key_far_from_every_field_gets_no_guess(tmp_path: Path) -> None:
    error = error_of(write(tmp_path, "r.yaml", "subtype: p3dx\nlaser_port: COM3\n"))
    assert (error.key, error.line) == ("laser_port", 2)
    assert "did you mean" not in str(error)


def test_cross_field_problem_in_a_partial_file_points_at_the_given_key(tmp_path: Path) -> None:
    error = error_of(write(tmp_path, "r.yaml", "subtype: p3dx\ntrans_vel_top_mps: 0.5\n"))
    assert (error.key, error.line) == ("trans_vel_max_mps", 2)


def test_yaml_syntax_error_names_file_and_line(tmp_path: Path) -> None:
    error = error_of(write(tmp_path, "r.yaml", "subtype: p3dx\ntheta: [1, 2\na_m: 0.2\n"))
    assert error.path == str(tmp_path / "r.yaml") and error.line is not None
    assert 2 <= error.line <= 3
    assert "YAML syntax error" in str(error)


@pytest.mark.parametrize(
    "name, text, expected",
    [
        ("empty.yaml", "", "got nothing"),
        ("list.yaml", "- 1\n- 2\n", "expected a mapping"),
        ("robot.json", "{}", "expected a .yaml, .yml or .p"),
        ("latin1.yaml", "model: caf\xe9\n", "expected UTF-8"),
    ],
)
def test_unusable_files_are_named(tmp_path: Path, name: str, text: str, expected: str) -> None:
    path = tmp_path / name
    path.write_bytes(text.encode("latin-1"))
    error = error_of(path)
    assert error.path == str(path)
    assert expected in str(error)


def test_missing_file_is_named(tmp_path: Path) -> None:
    error = error_of(tmp_path / "nowhere.yaml")
    assert str(error).startswith(f"{tmp_path / 'nowhere.yaml'}: cannot read the file")
    error = error_of(tmp_path / "nowhere.p")
    assert "cannot read the file" in str(error)


def test_format_matches_what_params_to_yaml_writes(tmp_path: Path) -> None:
    path = tmp_path / "r.yaml"
    params_to_yaml(FROM_P, path, extra_comment="identified")
    assert path.read_text() == format_params_yaml(FROM_P, "identified")
    assert load_params(path) == FROM_P
