"""Scenario and fleet files: built-ins load; bad files name the file, the field and the reason."""

import math
from pathlib import Path

import pytest

from fleet.schemas.config import (
    BUILTIN_SCENARIOS,
    builtin_scenario_names,
    dump_scenario,
    load_fleet_config,
    load_scenario,
    parse_scenario,
)
from fleet.schemas.errors import SchemaError

DEPLOY = Path(__file__).resolve().parents[2] / "deploy"

GOOD = """
name = "t"
graph = "cycle"
[[robots]]
id = 1
model = "p3dx"
start_m = [0.0, 0.0]
offset_m = [0.0, 0.0]
[[robots]]
id = 2
model = "p3at"
start_m = [1.0, 0.0]
offset_m = [1.0, 0.0]
[[obstacles.boxes]]
center_m = [3.0, 3.0]
size_m = [1.0, 0.5]
"""


def _write(tmp_path, text, name="bad.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.mark.parametrize("name", builtin_scenario_names())
def test_builtins_load(name):
    scenario = load_scenario(name)
    assert scenario.name == name
    assert len(scenario.robots) >= 2


def test_good_file_loads(tmp_path):
    scenario = load_scenario(_write(tmp_path, GOOD, "good.toml"))
    assert scenario.ids == (1, 2)
    assert scenario.obstacles.boxes[0].size_m == (1.0, 0.5)


@pytest.mark.parametrize(
    ("edit", "field", "reason"),
    [
        (lambda t: t.replace("id = 1\n", "", 1), "robots.0.id", "Field required"),
        (lambda t: t.replace("id = 2", "id = 1"), "robots", "duplicate robot ids [1]"),
        (lambda t: t.replace('"p3at"', '"roomba"'), "robots.1.model", "unknown model 'roomba'"),
        (
            lambda t: t.replace("offset_m = [1.0, 0.0]", "offset_m = [1.0, 0.0, 2.0]"),
            "robots.1.offset_m",
            "offset must have 2 values, got 3",
        ),
        (
            lambda t: t.replace(
                'graph = "cycle"', 'graph = "explicit"\nadjacency = [[0, 1], [0, 0]]'
            ),
            "adjacency",
            "not strongly connected",
        ),
        (
            lambda t: t.replace("size_m = [1.0, 0.5]", "size_m = [-1.0, 0.5]"),
            "obstacles.boxes.0.size_m",
            "box size must be positive",
        ),
        (lambda t: t + "\nthis is = not [ toml", "", "not valid TOML"),
    ],
)
def test_bad_files_name_file_field_reason(tmp_path, edit, field, reason):
    path = _write(tmp_path, edit(GOOD))
    with pytest.raises(SchemaError) as info:
        load_scenario(path)
    text = str(info.value)
    assert str(path) in text
    assert field in text
    assert reason in text


def test_missing_file(tmp_path):
    """A path that does not exist says so, and names the built-ins (perhaps one was meant)."""
    with pytest.raises(SchemaError, match=r"nope.toml: no such scenario file \(built-in") as info:
        load_scenario(tmp_path / "nope.toml")
    assert all(name in str(info.value) for name in BUILTIN_SCENARIOS)
    with pytest.raises(SchemaError, match="cannot read scenario"):
        load_scenario(tmp_path)  # there, but a folder


def test_unknown_name_lists_the_builtins():
    with pytest.raises(SchemaError) as info:
        load_scenario("case9")
    text = str(info.value)
    assert text.startswith("unknown scenario 'case9': the built-in ones are "), text
    assert ", ".join(BUILTIN_SCENARIOS) in text


def test_parse_label_in_error():
    with pytest.raises(SchemaError, match=r"^mine: robots"):
        parse_scenario('name = "x"\nrobots = []', "mine")


def test_fleet_config(tmp_path):
    path = _write(
        tmp_path,
        """
fleet = "lab"
scenario = "case1"
[[robots]]
id = 1
link = "tcp:127.0.0.1:8101"
[[robots]]
id = 2
link = "serial:/dev/ttyUSB0"
""",
        "fleet.toml",
    )
    conf = load_fleet_config(path)
    assert conf.link_for(2) == "serial:/dev/ttyUSB0"
    assert conf.load_scenario().name == "case1"
    assert conf.zenoh.multicast_scouting is False
    bad = _write(tmp_path, 'fleet = "lab"\nscenario = "case1"\n[[robots]]\nid = 1\nlink = "usb"\n')
    with pytest.raises(SchemaError, match=r"robots\.0\.link: link must be"):
        load_fleet_config(bad)


@pytest.mark.parametrize("name", BUILTIN_SCENARIOS)
def test_dump_scenario_round_trips(name):
    scenario = load_scenario(name)
    text = dump_scenario(scenario)
    assert parse_scenario(text, f"{name} (dumped)") == scenario
    assert "rear_sonar" not in text  # fields at their defaults are left out


def test_dump_scenario_writes_floats_exactly_and_every_table():
    scenario = parse_scenario(
        'name = "x"\ngraph = "explicit"\nadjacency = [[0.0, 1.0], [1.0, 0.0]]\n'
        "[noise]\nsonar_range_std_m = 0.0123456789\n"
        '[[robots]]\nid = 1\nmodel = "p3at"\nstart_m = [0.1, -2.000000001]\nrear_sonar = true\n'
        '[[robots]]\nid = 2\nmodel = "p3dx"\nstart_m = [1e-9, 3.0]\n'
        "[[obstacles.circles]]\ncenter_m = [1.0, 1.0]\nradius_m = 0.3\n"
        "[[obstacles.walls]]\nstart_m = [0.0, 5.0]\nend_m = [5.0, 5.0]\n"
    )
    assert parse_scenario(dump_scenario(scenario)) == scenario


_SIM_FLEET = """
fleet = "lab"
scenario = "case1"
[[robots]]
id = 1
link = "tcp:127.0.0.1:8101"
pose_from_sim = true
[[robots]]
id = 2
link = "tcp:127.0.0.1:8102"
"""


def test_pose_from_sim_is_per_robot_and_on_by_default_for_tcp_links(tmp_path):
    text = _SIM_FLEET.replace('"tcp:127.0.0.1:8102"', '"tcp:127.0.0.1:8102"\npose_from_sim = false')
    conf = load_fleet_config(_write(tmp_path, _SIM_FLEET, "fleet.toml"))
    assert conf.pose_from_sim_for(1) is True
    assert conf.pose_from_sim_for(2) is True  # unset on a tcp link: asked
    assert conf.pose_from_sim_for(9) is False  # not listed, no link
    assert conf.pose_from_sim_for(9, "tcp:127.0.0.1:9000") is True  # an agent given --link
    assert conf.pose_from_sim_for(9, "serial:/dev/ttyUSB0") is False
    opted_out = load_fleet_config(_write(tmp_path, text, "out.toml"))
    assert opted_out.pose_from_sim_for(2) is False


def test_the_shipped_sim_fleet_anchors_every_robot_to_the_simulator():
    conf = load_fleet_config(DEPLOY / "fleet.sim.toml")
    assert [r.link for r in conf.robots] == ["tcp:127.0.0.1:8101", "tcp:127.0.0.1:8102"]
    assert all(conf.pose_from_sim_for(r.id) for r in conf.robots)
    assert conf.load_scenario().name == "case1"
    assert conf.security is None
    # Unset in the example: asked on its tcp links (simulators), never on serial (real robots).
    example = load_fleet_config(DEPLOY / "fleet.example.toml")
    for r in example.robots:
        assert example.pose_from_sim_for(r.id) == r.link.startswith("tcp:"), r


@pytest.mark.parametrize(
    ("edit", "field", "reason"),
    [
        (
            lambda t: t.replace('"tcp:127.0.0.1:8101"', '"serial:/dev/ttyUSB0"'),
            "robots.0",
            "pose_from_sim = true needs a simulator's tcp:HOST:PORT link, not "
            "'serial:/dev/ttyUSB0'",
        ),
        (
            lambda t: t.replace("pose_from_sim = true", 'pose_from_sim = "yes please"'),
            "robots.0.pose_from_sim",
            "Input should be a valid boolean",
        ),
        (
            lambda t: t.replace('scenario = "case1"', 'scenario = "case1"\npose_from_sim = true'),
            "pose_from_sim",
            "Extra inputs are not permitted",
        ),
    ],
)
def test_bad_pose_from_sim_names_file_field_reason(tmp_path, edit, field, reason):
    path = _write(tmp_path, edit(_SIM_FLEET), "fleet.toml")
    with pytest.raises(SchemaError) as info:
        load_fleet_config(path)
    text = str(info.value)
    assert text.startswith(f"{path}: {field}: "), text
    assert reason in text


def test_a_scenario_defines_a_robot_model_that_is_not_a_pioneer() -> None:
    from fleet.control.spec import fleet_spec

    root = Path(__file__).resolve().parents[2]
    scenario = load_scenario(str(root / "deploy" / "turtlebot3.toml"), root)
    burger = fleet_spec(scenario).models[1]
    assert (burger.name, burger.n_sonars, burger.max_v_m_s) == ("turtlebot3-burger", 8, 0.22)
    assert burger.sonar_heading_rad[2] == pytest.approx(math.pi / 2)
    text = (root / "deploy" / "turtlebot3.toml").read_text(encoding="utf-8")
    cases = (
        (text.replace('model = "turtlebot3-burger"', 'model = "roomba"'), "unknown model 'roomba'"),
        (text.replace('name = "turtlebot3-burger"', 'name = "p3dx"'), "is a built-in model"),
        (text.replace("sonar_min_m = 0.12", "sonar_min_m = 4.0"), "must be below sonar_max_m"),
        (text.replace("max_v_m_s = 0.22", "max_v_m_s = -1"), "max_v_m_s"),
    )
    for bad, reason in cases:
        with pytest.raises(SchemaError, match=reason):
            parse_scenario(bad, "tb.toml")
