# A test plant (issue 27): the paper's laboratory crane as it might really be, unlike the built-in defaults the
# gateway starts from. Used as `--plant` by `cranegw demo`, `sim-drive` and `cranegw demo --commission`: only the
# plant's keys count (cranegw.config.plant.PLANT_KEYS); the gateway keeps its own config.
crane:
  trolley_mass_kg: 9.1           # defaults: 7.0 (+30 %)
  payload_mass_kg: 1.45          # 1.025 (+41 %)
  rope_length_m: 0.95            # 0.75; the effective pendulum length (rope plus hook)
  gravity_m_s2: 9.8
  friction_coulomb_n: 6.2        # 4.4 (+41 %)
  friction_xi_m_s: 0.01
  friction_kr_n_s2_m2: 0.8       # 0.5
sim:
  sensors:
    angle_offset_deg: 0.3        # the swing sensor's zero offset
    angle_noise_deg: 0.01
    position_noise_m: 0.000005
