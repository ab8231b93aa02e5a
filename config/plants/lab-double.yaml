# A test plant (issue 27) with a double pendulum: lab-heavy's crane with its payload on a 0.25 m rigging below a
# 0.4 kg hook (the simulated plant only). Commissioning finds the primary mode's effective length and reports the
# second frequency. Used as `--plant` by `cranegw demo`, `sim-drive` and `cranegw demo --commission`: only the
# plant's keys count (cranegw.config.plant.PLANT_KEYS); the gateway keeps its own config.
crane:
  trolley_mass_kg: 9.1           # defaults: 7.0 (+30 %)
  payload_mass_kg: 1.45          # 1.025 (+41 %)
  rope_length_m: 0.75            # the rope to the hook
  gravity_m_s2: 9.8
  friction_coulomb_n: 6.2        # 4.4 (+41 %)
  friction_xi_m_s: 0.01
  friction_kr_n_s2_m2: 0.8       # 0.5
  hook_mass_kg: 0.4
  rigging_length_m: 0.25
sim:
  sensors:
    angle_offset_deg: 0.3        # the swing sensor's zero offset
    angle_noise_deg: 0.01
    position_noise_m: 0.000005
