"""Scenario files: defaults, overrides, and one error naming the key for each bad field."""

import dataclasses

import numpy as np
import pytest

from npgmv_robotics.errors import ConfigError
from npgmv_robotics.scenario.schema import SCHEMA, load_config, parse_override, scenario_names
from npgmv_robotics.scenario.settings import DERIVED_FIELDS, SECTION_SETTINGS
from npgmv_robotics.scenario.setup import Setup, build_controller


def test_shipped_scenario_has_the_papers_design():
    cfg = load_config("paper-two-link")
    assert "paper-two-link" in scenario_names()
    assert cfg.get("controller.ts") == 0.002
    assert cfg.get("controller.kd") == 100.0 and cfg.get("controller.kp") == 2000.0
    assert cfg.get("controller.rho") == 1.0 and cfg.get("plant.tau_limit") == 1e4
    assert cfg.resolve_path("robot.urdf").name == "two_link_planar.urdf"


def test_overrides_take_toml_literals_and_bare_words():
    assert parse_override("controller.horizon=10") == ("controller.horizon", 10)
    assert parse_override("controller.type=pd") == ("controller.type", "pd")
    assert parse_override("controller.kp=[1.0, 2.0]") == ("controller.kp", [1.0, 2.0])
    cfg = load_config("paper-two-link", ["controller.rho=0.1", "controller.type=pd"])
    assert cfg.get("controller.rho") == 0.1 and cfg.get("controller.type") == "pd"


def test_controller_delay_follows_the_plant_unless_given():
    follows = load_config("paper-two-link", ["plant.delay=3"])
    assert follows.controller.delay == 3 and not follows.controller.delay_given
    assert follows.get("controller.delay") is None  # the schema's value: as the user gave it
    cfg = load_config("paper-two-link", ["plant.delay=3", "controller.delay=1"])
    assert cfg.controller.delay == 1 and cfg.controller.delay_given


def test_validate_adds_no_key_outside_the_schema():
    cfg = load_config("paper-two-link", ["plant.delay=2"])
    for section, keys in SCHEMA.items():
        assert set(cfg.sections[section]) == set(keys)


def test_each_role_has_typed_settings_with_the_schema_keys():
    cfg = load_config("paper-two-link", ["controller.horizon=7", "plant.substeps=3"])
    for section, kind in SECTION_SETTINGS.items():
        names = {f.name for f in dataclasses.fields(kind)}
        assert names - set(DERIVED_FIELDS.get(section, ())) == set(SCHEMA[section])
        settings = getattr(cfg, section)
        assert isinstance(settings, kind)
        for key in SCHEMA[section]:
            if key != "delay":  # derived: controller.delay follows plant.delay
                assert getattr(settings, key) == cfg.sections[section][key]
    assert cfg.controller.horizon == 7 and cfg.plant.substeps == 3
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.controller.horizon = 3  # type: ignore[misc]


@pytest.mark.parametrize(
    "override, key",
    [
        ("controller.horizn=3", "controller.horizn"),
        ("plant.colour=1", "plant.colour"),
        ("controller.horizon=-1", "controller.horizon"),
        ("controller.horizon=2.5", "controller.horizon"),
        ("controller.ts=0", "controller.ts"),
        ("controller.ts=-0.001", "controller.ts"),
        ("controller.rho=nan", "controller.rho"),
        ("controller.kp=inf", "controller.kp"),
        ("controller.kd=[1.0, 'a']", r"controller.kd\[1\]"),
        ("plant.delay=-2", "plant.delay"),
        ("plant.tau_limit=0", "plant.tau_limit"),
        ("controller.type=lqr", "controller.type"),
        ("robot.urdf=/no/such/arm.urdf", "robot.urdf"),
        ("trajectory.file=missing.toml", "trajectory.file"),
        ("controller.kp=[1.0, 2.0, 3.0]", "controller.kp"),
    ],
)
def test_each_bad_field_is_named(override, key):
    with pytest.raises(ConfigError, match=key):
        cfg = load_config("paper-two-link", [override])
        setup = Setup.from_config(cfg)
        build_controller(cfg, setup.robot)


def test_unknown_scenario_and_bad_toml(tmp_path):
    with pytest.raises(ConfigError, match="no scenario"):
        load_config("no-such-scenario")
    bad = tmp_path / "bad.toml"
    bad.write_text("[controller\nts = 1")
    with pytest.raises(ConfigError, match="TOML syntax"):
        load_config(str(bad))
    with pytest.raises(ConfigError, match="file not found"):
        load_config(str(tmp_path / "absent.toml"))


def test_robot_source_must_be_exactly_one(tmp_path):
    cfg = tmp_path / "two.toml"
    cfg.write_text('[robot]\nurdf = "a.urdf"\nmodel = "ur5"\n')
    with pytest.raises(ConfigError, match="exactly one"):
        load_config(str(cfg))


def test_user_scenario_resolves_paths_next_to_it(tmp_path):
    root = load_config("paper-two-link").resolve_path("robot.urdf").parent.parent
    (tmp_path / "arm.urdf").write_text((root / "urdf" / "two_link_planar.urdf").read_text())
    (tmp_path / "ref.toml").write_text(
        "waypoints = [[0.0, 0.0], [0.2, -0.1]]\nmax_velocity = 1.0\nmax_acceleration = 5.0\n"
        "max_jerk = 50.0\n"
    )
    (tmp_path / "mine.toml").write_text(
        '[robot]\nurdf = "arm.urdf"\n[trajectory]\nfile = "ref.toml"\n[controller]\nhorizon = 3\n'
    )
    setup = Setup.from_config(load_config(str(tmp_path / "mine.toml")))
    assert setup.reference.q.shape[1] == 2
    np.testing.assert_allclose(setup.loop.tau_limit, 1e4)  # from the URDF's effort limits


def test_weighting_in_state_space_form_equals_the_pd_weighting_from_gains():
    ts, kp, kd = 0.002, 2000.0, 100.0
    ss = [
        "weighting.A=[[0.0, 0.0], [0.0, 0.0]]",
        "weighting.B=[[1.0, 0.0], [0.0, 1.0]]",
        f"weighting.C=[[{-kd / ts}, 0.0], [0.0, {-kd / ts}]]",
        f"weighting.D=[[{kp + kd / ts}, 0.0], [0.0, {kp + kd / ts}]]",
    ]
    short = ["trajectory.settle_s=0.0", "controller.horizon=3"]
    a = Setup.from_config(load_config("paper-two-link", short)).run()
    b = Setup.from_config(load_config("paper-two-link", short + ss)).run()
    np.testing.assert_allclose(b.tau, a.tau, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize(
    "override, key",
    [
        ("weighting.D=[[1.0, 2.0, 3.0]]", "weighting.D"),
        ("weighting.A=[[0.0]]", "weighting"),
        ("weighting.D=[[1.0, 0.0], [0.0]]", "weighting.D"),
    ],
)
def test_bad_state_space_weighting_is_named(override, key):
    with pytest.raises(ConfigError, match=key):
        cfg = load_config("paper-two-link", [override])
        build_controller(cfg, Setup.from_config(cfg).robot)


def test_a_bad_trajectory_file_is_named_by_its_key_through_the_scenario(tmp_path):
    trajectory = tmp_path / "t.toml"
    trajectory.write_text(
        "waypoints = [[0.0, 0.0], [0.5, 0.5]]\nmax_velocity = [1.0, -1.0]\n"
        "max_acceleration = 2.0\nmax_jerk = 3.0\n"
    )
    config = load_config("paper-two-link", [f"trajectory.file={str(trajectory)!r}"])
    with pytest.raises(ConfigError) as info:
        Setup.from_config(config)
    assert info.value.field == "trajectory.max_velocity"
    assert "finite and > 0" in info.value.message


def test_a_bad_argument_below_is_re_raised_under_the_users_key():
    config = load_config("paper-two-link", ["controller.stability_check=off"])
    robot = Setup.from_config(config).robot
    with pytest.raises(ConfigError) as info:
        build_controller(config.with_values(**{"controller.ts": -1.0}), robot)
    assert info.value.field == "controller.ts"


def test_pd_with_inertia_scaling_is_not_told_that_model_friction_does_nothing():
    from npgmv_robotics.scenario.setup import say_what_is_ignored

    scaled = load_config(
        "paper-two-link",
        [
            "controller.type=pd",
            'controller.fc_scaling="inertia"',
            "controller.model_friction=false",
        ],
    )
    plain = load_config("paper-two-link", ["controller.type=pd", "controller.model_friction=false"])
    assert "controller.model_friction" not in say_what_is_ignored(scaled)
    assert "controller.model_friction" in say_what_is_ignored(plain)
