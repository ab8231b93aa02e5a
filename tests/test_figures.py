"""Honest figures and config (issue 22): a move that did not settle says so, a target the gateway refuses is
refused offline too, a diverging model names its cause, and a config is checked as `run` will use it."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from cranegw.analysis import replay
from cranegw.analysis.simulation import simulate
from cranegw.cli.exitcodes import ExitCode
from cranegw.cli.main import main as cli_main
from cranegw.config import Config, ConfigError, axis_names, load_config, with_overrides
from cranegw.config.cycle import load_cycle
from cranegw.config.profile import load_profile
from cranegw.control.commands import MoveRefused, travel_problem
from cranegw.core.law import ControlLaw
from cranegw.core.metrics import SettleRule
from cranegw.core.physics import ModelDiverged, mass_ratio_limit, model_range_problems
from cranegw.gateway import Gateway, GatewayState
from cranegw.protocol.base import Sample

ROOT = Path(__file__).resolve().parents[1]
CRANEGW = str(Path(sys.executable).with_name("cranegw"))
HEAVY = "crane:\n  trolley_mass_kg: 0.02\n  payload_mass_kg: 1000000\n"     # m/M = 5e7


def _cranegw(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run([CRANEGW, *args], capture_output=True, text=True, timeout=timeout, check=False)


# ---- a move that did not settle ----------------------------------------------------------------------------

@pytest.mark.slow
def test_simulate_of_a_move_cut_short_reports_never_settled_and_exits_4():
    """5.5 s of the paper's move: the swing still 1.44°, the trolley short of the target."""
    done = _cranegw("simulate", "--duration", "5.5", "--json")
    assert done.returncode == ExitCode.TIMEOUT, done.stderr
    out = json.loads(done.stdout)
    assert out["settled"] is False and out["ts_s"] is None and out["tst_s"] is None
    assert out["variation_n_per_6s"] is None
    assert "did not settle within 5.5 s" in done.stderr
    text = _cranegw("simulate", "--duration", "5.5")
    assert text.returncode == ExitCode.TIMEOUT
    assert "— (never settled)" in text.stdout and "settled                  no" in text.stdout


@pytest.mark.slow
def test_simulate_of_a_settled_move_says_so_and_exits_0():
    done = _cranegw("simulate", "--json")
    assert done.returncode == ExitCode.OK, done.stderr
    out = json.loads(done.stdout)
    assert out["settled"] is True and 5.0 < out["ts_s"] < 10.0


@pytest.mark.slow
def test_a_demo_cut_short_and_the_replay_of_its_log_report_never_settled(tmp_path, capsys):
    logs = tmp_path / "logs"
    code = cli_main(["demo", "--duration", "5.5", "--json", "--log-dir", str(logs), "--plot", str(tmp_path / "p.png")])
    out = json.loads(capsys.readouterr().out)
    assert code == ExitCode.TIMEOUT
    assert out["settled"] is False and out["ts_s"] is None
    assert out["residual_swing_deg"] > 0.5                     # the swing the move still had
    files = replay.log_files([str(logs)])
    cfg = replay.config_of(files)
    summary = replay.analyse(replay.load_run(files), SettleRule.from_config(cfg))
    (move,) = summary["moves"]
    assert move["settled"] is False and move["ts_s"] is None and move["tsp_s"] is None


def test_a_trolley_that_never_reached_its_target_has_no_settling_time():
    """A drive too weak for the girder friction (2 N against fr0 = 4.4 N) creeps: within the band of its own
    final position over the last samples, far from the target (tst was the last sample's time)."""
    m = simulate(with_overrides(Config(), controller={"force_limit_n": 2.0}), 0.6, 5.0).metrics
    assert m.final_error_m < -0.1
    assert m.tst_s is None and m.ts_s is None and not m.settled


# ---- targets outside the travel limits -----------------------------------------------------------------------

def test_simulate_refuses_a_target_beyond_the_travel_limits_as_move_does():
    done = _cranegw("simulate", "--target", "1000000")
    assert done.returncode == ExitCode.REFUSED
    assert "outside the travel limits -0.1 … 2 m" in done.stderr and done.stdout == ""
    # the gateway's own refusal of that move, word for word
    gw = Gateway(Config())
    assert gw.request(0.0, "move", 1000000.0).message in done.stderr
    assert travel_problem(Config(), (1000000.0,)) == gw.request(0.0, "move", 1000000.0).message
    with pytest.raises(MoveRefused):
        simulate(Config(), -0.2, 1.0, kinematic=True)


def test_simulate_refuses_the_bridge_beyond_its_own_limits():
    two = load_config(ROOT / "config" / "two-axis.yaml")
    with pytest.raises(MoveRefused, match="bridge target 9 m outside the travel limits"):
        simulate(two, (0.6, 9.0), 1.0)


@pytest.mark.slow
def test_demo_refuses_a_target_beyond_the_travel_limits_with_the_same_code(tmp_path, capsys):
    code = cli_main(["demo", "--target", "5", "--log-dir", str(tmp_path), "--plot", str(tmp_path / "p.png")])
    assert code == ExitCode.REFUSED
    assert "outside the travel limits" in capsys.readouterr().err


# ---- a diverging model ----------------------------------------------------------------------------------------

@pytest.mark.slow
def test_simulate_of_a_diverging_crane_names_the_mass_ratio(tmp_path):
    config = tmp_path / "heavy.yaml"
    config.write_text(HEAVY)
    done = _cranegw("simulate", "--config", str(config))
    assert done.returncode == ExitCode.FAILED
    assert "cannot convert" not in done.stderr
    assert "the simulated crane diverged at t = " in done.stderr
    assert "mass ratio m/M = 1e+06 kg / 0.02 kg = 5e+07 is outside the crane model's range" in done.stderr


@pytest.mark.slow
def test_demo_reports_the_simulated_crane_diverging_not_the_encoder(tmp_path, capsys):
    config = tmp_path / "heavy.yaml"
    config.write_text(HEAVY)
    code = cli_main(["demo", "--config", str(config), "--log-dir", str(tmp_path / "logs"),
                     "--plot", str(tmp_path / "p.png")])
    err = capsys.readouterr().err
    assert code == ExitCode.FAILED
    assert "the simulated crane diverged" in err and "mass ratio" in err
    assert "encoder" not in err


def test_sim_drive_stops_with_the_divergence_not_a_traceback(tmp_path):
    """The stand-alone simulated drive, swinging 2° from the start: it diverges without a command (in real time
    its swing rate may first leave its frame's range: that too is reported with the model's range)."""
    config = tmp_path / "heavy.yaml"
    config.write_text(HEAVY + "sim:\n  initial_swing_deg: 2.0\n")
    done = subprocess.run([str(Path(sys.executable).with_name("sim-drive")), "--config", str(config), "--bus",
                           "virtual:i22-figures"], capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 1
    assert "sim-drive: " in done.stderr and "mass ratio m/M = 1e+06 kg / 0.02 kg" in done.stderr
    assert "Traceback" not in done.stderr


def test_the_models_range_is_where_its_step_resolves_the_coupled_swing():
    cfg = Config()
    limit = mass_ratio_limit(0.75, cfg.crane.gravity_m_s2, cfg.sim.model_step_s)
    assert limit == pytest.approx(0.75 / 9.8 * 1e6 - 1.0)
    assert model_range_problems(cfg) == []                      # the paper's crane: m/M = 0.146
    for name in ("industrial.yaml", "two-axis.yaml", "hoist.yaml", "paper.yaml"):
        assert model_range_problems(load_config(ROOT / "config" / name)) == []
    inside = with_overrides(cfg, crane={"payload_mass_kg": 7.0 * limit * 0.99})
    outside = with_overrides(cfg, crane={"payload_mass_kg": 7.0 * limit * 1.01})
    assert model_range_problems(inside) == [] and len(model_range_problems(outside)) == 1
    # the plant the simulator integrates: sim.payload_mass_kg counts, and the shortest rope of a hoist
    assert model_range_problems(with_overrides(cfg, sim={"payload_mass_kg": 7.0 * limit * 1.01}))
    hoisting = with_overrides(cfg, crane={"payload_mass_kg": 7.0 * limit * 0.9}, hoist={"drive": "velocity"})
    assert "at the rope 0.3 m" in model_range_problems(hoisting)[0]


def test_a_diverging_two_axis_crane_names_its_cause_too():
    two = load_config(ROOT / "config" / "two-axis.yaml")
    heavy = with_overrides(two, crane={"trolley_mass_kg": 0.02, "payload_mass_kg": 1e6})
    with pytest.raises(ModelDiverged, match="outside the crane model's range"):
        simulate(heavy, (0.6, 0.4), 2.0)


def test_a_control_law_that_diverges_stops_simulate_with_the_time(monkeypatch):
    update = ControlLaw.update

    def diverging(self, t, *args, **kwargs):
        commands = update(self, t, *args, **kwargs)
        if t >= 0.5:
            for c in commands:
                c.force = math.nan
        return commands

    monkeypatch.setattr(ControlLaw, "update", diverging)
    with pytest.raises(RuntimeError, match=r"the control law diverged at t = 0\.500 s: the sun-fang planner"):
        simulate(Config(), 0.6, 2.0)


def test_the_gateway_faults_on_a_non_finite_sample_naming_it():
    """A DBC or EDS float signal can carry NaN; a NaN swing used to pass every comparison."""
    for name, values in (("swing", {"swing_angle_rad": math.nan, "swing_rate_rad_s": 0.0}),
                         ("encoder", {"position_m": math.inf})):
        gw = Gateway(Config())
        gw.protocol.receive = lambda *args, name=name, values=values: Sample(name, values, 1, "ok")
        assert gw.on_frame(0.0, 0x123, bytes(8)) == "implausible"
        assert gw.state is GatewayState.FAULT
        assert "non-finite" in gw.fault and next(iter(values)) in gw.fault


# ---- config -----------------------------------------------------------------------------------------------------

def test_config_check_warns_about_a_mass_ratio_outside_the_models_range(tmp_path):
    config = tmp_path / "heavy.yaml"
    config.write_text(HEAVY)
    done = _cranegw("config", "check", str(config))
    assert done.returncode == ExitCode.OK
    assert f"{config}: warning: payload/trolley mass ratio m/M" in done.stdout and "m/M ≤ 7.65e+04" in done.stdout
    assert done.stdout.endswith(f"{config}: ok (1 warning(s))\n")


def test_config_check_refuses_an_unknown_socket_group_as_run_does(tmp_path):
    config = tmp_path / "group.yaml"
    config.write_text("daemon:\n  socket_group: no-such-group-cranegw\n")
    done = _cranegw("config", "check", str(config))
    assert done.returncode == ExitCode.USAGE
    assert "daemon.socket_group: no group 'no-such-group-cranegw' on this system" in done.stdout
    config.write_text("daemon:\n  socket_group: root\n")
    assert _cranegw("config", "check", str(config)).returncode == ExitCode.OK


def test_duplicate_keys_are_refused_naming_both_lines(tmp_path):
    config = tmp_path / "dup.yaml"
    config.write_text("planner:\n  kind: zv\n  swing_gain: 8.0\n  kind: sun-fang\n"
                      "crane: {}\ncrane:\n  gravity_m_s2: 9.81\n")
    with pytest.raises(ConfigError) as info:
        load_config(config)
    assert info.value.problems == [f"{config}: key 'planner.kind' given twice, at line 2 and line 4",
                                   f"{config}: key 'crane' given twice, at line 5 and line 6"]
    done = _cranegw("config", "check", str(config))
    assert done.returncode == ExitCode.USAGE and "key 'planner.kind' given twice, at line 2 and line 4" in done.stdout
    config.write_text("planner:\n  <<: {kind: zv}\n  kind: sun-fang\n")   # a merge overrides by design
    assert load_config(config).planner.kind == "sun-fang"


def _shipped_crane_configs() -> list[Path]:
    """config/*.yaml but the master-switch profiles and the sample cycles (each of which must load as one; a
    cycle-NAME.yaml for the crane of NAME.yaml)."""
    configs = []
    for path in sorted((ROOT / "config").glob("*.yaml")):
        if "steps" in yaml.safe_load(path.read_text()):
            load_profile(path)
        elif path.name.startswith("cycle-"):
            crane = load_config(path.with_name(path.name.removeprefix("cycle-")))
            assert load_cycle(path, axis_names(crane), crane.hoist.drive != "none").entries
        else:
            configs.append(path)
    assert len(configs) >= 10
    return configs


def test_every_shipped_config_but_the_papers_uses_the_chatter_free_law():
    default = Config().controller
    for path in _shipped_crane_configs():
        cfg = load_config(path)
        c = cfg.controller
        law = (c.friction_compensation, c.velocity_estimator, cfg.planner.swing_angle_filter_s)
        if path.name == "paper.yaml":
            assert law == ("measured", "difference", 0.0)
        else:
            assert law[:2] == (default.friction_compensation, default.velocity_estimator), path.name
            assert law[2] > 0.0, path.name


@pytest.mark.slow
def test_every_shipped_config_checks_clean():
    for path in _shipped_crane_configs():
        done = _cranegw("config", "check", str(path))
        assert done.returncode == ExitCode.OK and done.stdout == f"{path}: ok\n", (path.name, done.stdout)
