"""The config schema: clear errors listing every problem, YAML 1.2 numbers, overrides."""

from pathlib import Path

import pytest

from cranegw.config import Config, ConfigError, config_from_mapping, load_config, with_overrides

ROOT = Path(__file__).resolve().parents[1]


def test_every_problem_is_listed_with_key_value_and_bound(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("crane:\n  rope_length_m: .nan\n  trolley_mass: 7\nplanner:\n  kind: pid\n"
                    "bus:\n  interface: nosuch\ndaemon:\n  period_s: 0.5\n")
    with pytest.raises(ConfigError) as err:
        load_config(path)
    problems = err.value.problems
    assert len(problems) == 5
    text = "\n".join(problems)
    for expected in ("crane.rope_length_m = nan: must be a finite number", "crane.trolley_mass: unknown key",
                     "planner.kind = 'pid': must be one of", "bus.interface = 'nosuch'",
                     "daemon.period_s = 0.5: must be ≤ 0.02 s"):
        assert expected in text


def test_yaml_numbers_without_a_dot_are_numbers_and_overflow_is_refused(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("sim:\n  sensors:\n    encoder_resolution_m: 1e-5\n")
    assert load_config(path).sim.sensors.encoder_resolution_m == 1e-5
    path.write_text("sim:\n  sensors:\n    position_noise_m: 1e999\n")
    with pytest.raises(ConfigError, match="must be a finite number"):
        load_config(path)


def test_unreadable_and_malformed_files(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("crane: [1, 2\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(bad)
    bad.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match="must be a mapping"):
        load_config(bad)


def test_relative_dbc_path_is_relative_to_the_config_file(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("frames:\n  dbc: my.dbc\n")
    assert load_config(path).frames.dbc == str((tmp_path / "my.dbc").resolve())


def test_overrides_are_validated_like_a_file():
    assert with_overrides(Config(), planner={"reference.epsilon": 2.0}).planner.reference.epsilon == 2.0
    with pytest.raises(ConfigError):
        with_overrides(Config(), planner={"swing_gain": -1.0})
    with pytest.raises(ConfigError, match="travel_min_m"):
        config_from_mapping({"limits": {"travel_min_m": 1.0, "travel_max_m": 0.5}})


def test_an_unquoted_on_is_refused_with_the_yaml_reason(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("controller:\n  acceleration_feedforward: on\n")
    with pytest.raises(ConfigError, match=r'acceleration_feedforward = True: must be a string \(YAML reads unquoted'):
        load_config(path)
    path.write_text('controller:\n  acceleration_feedforward: "on"\n')
    assert load_config(path).controller.acceleration_feedforward == "on"


@pytest.mark.parametrize("name", ["paper.yaml", "tuned-low-swing.yaml", "tuned-fast-settling.yaml", "min-time.yaml"])
def test_the_shipped_configs_load(name):
    cfg = load_config(ROOT / "config" / name)
    assert cfg.crane == Config().crane                  # every shipped config is the paper's crane


def test_the_lockstep_drive_waits_must_exceed_the_gateway_s_give_up():
    cfg = with_overrides(Config(), daemon={"lockstep_wait_s": 2.0}, sim={"lockstep_resend_s": 3.0})
    assert cfg.daemon.lockstep_wait_s == 2.0 and cfg.sim.lockstep_resend_s == 3.0
    with pytest.raises(ConfigError) as err:
        config_from_mapping({"daemon": {"lockstep_wait_s": 2.5}, "sim": {"lockstep_resend_s": 2.0}})
    assert err.value.problems == ["<mapping>: sim.lockstep_resend_s = 2 s must exceed daemon.lockstep_wait_s = 2.5 s "
                                  "(a lockstep gateway waiting for a lost frame is silent that long)"]
    with pytest.raises(ConfigError, match=r"sim\.lockstep_command_timeout_s = 1 s must exceed"):
        config_from_mapping({"daemon": {"lockstep_wait_s": 1.0}, "sim": {"lockstep_command_timeout_s": 1.0}})

