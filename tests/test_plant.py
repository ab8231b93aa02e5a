"""The plant split (issue 27): the simulated crane takes a plant config's true parameters, the gateway keeps its own."""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cranegw.cli.demo import LocalCrane
from cranegw.config import Config, ConfigError, config_from_mapping, load_config, with_overrides
from cranegw.config.plant import PLANT_KEYS, plant_config

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
PLANT = ROOT / "config" / "plants" / "lab-heavy.yaml"


def test_the_drive_config_takes_exactly_the_plant_keys():
    gateway = config_from_mapping({"controller": {"kp_n_m": 300.0}, "crane": {"swing_sensor_zero_deg": 0.1}})
    plant = load_config(PLANT)
    drive = plant_config(gateway, plant)
    for section, keys in PLANT_KEYS.items():
        for key in keys:
            assert getattr(getattr(drive, section), key) == getattr(getattr(plant, section), key), (section, key)
    assert drive.crane.trolley_mass_kg == 9.1 and drive.sim.sensors.angle_offset_deg == 0.3
    # the gateway's own keys stay: gains, and its belief about the swing sensor's zero
    assert drive.controller.kp_n_m == 300.0 and drive.crane.swing_sensor_zero_deg == 0.1
    assert drive.protocol == gateway.protocol and drive.frames == gateway.frames


def test_a_plant_with_other_axes_is_refused():
    two_axis = load_config(ROOT / "config" / "two-axis.yaml")
    with pytest.raises(ConfigError, match="must be the same"):
        plant_config(Config(), two_axis)


def test_local_crane_simulates_the_plant_while_the_gateway_keeps_its_config():
    async def scenario() -> None:
        crane = LocalCrane(with_overrides(Config(), daemon={"tick_source": "lockstep"}), plant=load_config(PLANT))
        async with crane:
            while not crane.daemon.gateway.ready():
                await asyncio.sleep(0.01)
            model = crane.drive.node.model
            assert model.plant.trolley_mass_kg == 9.1 and model.plant.rope_length_m == 0.95
            assert crane.daemon.gateway.cfg.crane.trolley_mass_kg == 7.0
            # the sensor's zero offset reaches the gateway: the payload hangs still, the sensor reads 0.3°
            assert crane.daemon.gateway.status(0.0)["swing_angle_deg"] == pytest.approx(0.3, abs=0.011)

    asyncio.run(asyncio.wait_for(scenario(), 60))


def test_installed_demo_with_a_plant_moves_another_crane(tmp_path):
    runs = {}
    for name, extra in (("defaults", []), ("plant", ["--plant", str(PLANT)])):
        out = subprocess.run([str(BIN / "cranegw"), "demo", "--json", "--log-dir", str(tmp_path / name), *extra],
                             capture_output=True, text=True, timeout=120)
        assert out.returncode in (0, 4), out.stderr
        runs[name] = json.loads(out.stdout)
    # the defaults' move settles quietly; on the heavier plant with a sensor offset the same config does not
    assert runs["defaults"]["residual_swing_deg"] < 0.1
    assert runs["plant"]["residual_swing_deg"] > 0.3


def test_installed_sim_drive_takes_the_plant(tmp_path):
    bad = tmp_path / "two.yaml"
    bad.write_text("axes:\n  bridge:\n    carriage_mass_kg: 20\n")
    out = subprocess.run([str(BIN / "sim-drive"), "--plant", str(bad), "--bus", "virtual:x"], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 2 and "must be the same" in out.stderr
    proc = subprocess.Popen([str(BIN / "sim-drive"), "--plant", str(PLANT), "--bus", "virtual:x", "--lockstep"],
                            stderr=subprocess.PIPE, text=True)
    try:
        line = ""
        deadline = time.monotonic() + 60
        while "simulated" not in line and time.monotonic() < deadline:
            line = proc.stderr.readline()
        assert f"with the plant {PLANT}" in line, line
    finally:
        proc.terminate()
        proc.wait(30)
