"""The plant split: which keys of a config are the simulated crane's truth, and the simulated drive's config.

`sim-drive --plant CONFIG` and `cranegw demo --plant CONFIG` give the simulated crane CONFIG's physical
parameters while the gateway keeps its own config: the situation of a real site, where the gateway's config
is what someone believes about the crane. `PLANT_KEYS` is the one list of what the plant takes from CONFIG;
everything else (protocol, frames, bus, gains, limits, timing, the simulator's own behaviour) stays the
gateway's, so that both sides speak the same frames.
"""

from __future__ import annotations

from cranegw.config.loading import ConfigError, config_from_mapping, config_to_mapping
from cranegw.config.schema import Config

# section → keys the simulated plant takes from the plant config (the crane's physics and its sensors)
PLANT_KEYS: dict[str, tuple[str, ...]] = {
    "crane": ("trolley_mass_kg", "payload_mass_kg", "rope_length_m", "gravity_m_s2", "friction_coulomb_n",
              "friction_xi_m_s", "friction_kr_n_s2_m2", "hook_mass_kg", "rigging_length_m",
              "hook_offset_m"),
    "sim": ("rope_length_m", "payload_mass_kg", "initial_swing_deg", "initial_swing_y_deg", "sensors"),
}
# keys of each axis's entry (`axes.<axis>`) that are the plant's
PLANT_AXIS_KEYS = ("carriage_mass_kg", "friction_coulomb_n", "friction_xi_m_s", "friction_kr_n_s2_m2",
                   "encoder_resolution_m", "position_noise_m")


def plant_config(gateway: Config, plant: Config) -> Config:
    """The simulated drive's config: the gateway's, with the `PLANT_KEYS` of `plant`. Both must name the same
    axes (the plant cannot add a bridge the gateway does not drive)."""
    if set(plant.axes) - {"trolley"} != set(gateway.axes) - {"trolley"}:
        raise ConfigError([f"the plant {plant.source} has the axes {', '.join(sorted(plant.axes)) or 'trolley'}, "
                           f"the gateway's config {gateway.source} "
                           f"{', '.join(sorted(gateway.axes)) or 'trolley'}: they must be the same"])
    data = config_to_mapping(gateway)
    truth = config_to_mapping(plant)
    for section, keys in PLANT_KEYS.items():
        for key in keys:
            data[section][key] = truth[section][key]
    for name in set(data["axes"]) | set(truth["axes"]):
        entry = data["axes"].setdefault(name, {})
        for key in PLANT_AXIS_KEYS:
            entry[key] = truth["axes"].get(name, {}).get(key)
    return config_from_mapping(data, f"{gateway.source} with the plant {plant.source}")
