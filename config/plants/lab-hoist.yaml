# A test plant with a hoist (issue 27): config/hoist.yaml's laboratory crane as it might really be, with the hook
# and rigging 0.1 m below the rope's end. Used as `--plant` beside `--config config/hoist.yaml` by `cranegw demo
# --commission` and `sim-drive`: only the plant's keys count (cranegw.config.plant.PLANT_KEYS); the gateway keeps
# its own config. The hoist section is here only because a hook offset needs a hoist (the gateway's drives it).
crane:
  trolley_mass_kg: 9.1           # config/hoist.yaml: 7.0 (+30 %)
  payload_mass_kg: 1.45          # 1.025 (+41 %)
  rope_length_m: 0.75            # the rope at start, as config/hoist.yaml's: the hoist encoder reads it
  hook_offset_m: 0.1             # 0: the payload swings 0.1 m below the rope's end
  gravity_m_s2: 9.8
  friction_coulomb_n: 6.2        # 4.4 (+41 %)
  friction_xi_m_s: 0.01
  friction_kr_n_s2_m2: 0.8       # 0.5
hoist:
  drive: velocity
  rope_length_min_m: 0.3
  rope_length_max_m: 1.5
sim:
  sensors:
    angle_offset_deg: 0.3        # the swing sensor's zero offset
    angle_noise_deg: 0.01
    position_noise_m: 0.000005
