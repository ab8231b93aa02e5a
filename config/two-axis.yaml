# The paper's crane on a bridge: a two-axis overhead crane (Sun & Fang 2013, Remark 3). The trolley (x) is the
# paper's: M = 7 kg, m = 1.025 kg, l = 0.75 m, its friction and gains. It runs on a bridge girder (y) of 20 kg —
# about three times the trolley, as on a small laboratory bridge crane — whose drive moves bridge, trolley
# and payload (28.0 kg), against a friction of its own. The bridge's PD gains are the trolley's scaled with
# the moved mass (28.025 / 8.025 = 3.49), so that both axes track the planned line alike; its drive has the
# force for it. Keys, units and bounds: README.md, "Configuration reference".
crane:
  trolley_mass_kg: 7.0
  payload_mass_kg: 1.025
  rope_length_m: 0.75
  gravity_m_s2: 9.8
  friction_coulomb_n: 4.4
  friction_xi_m_s: 0.01
  friction_kr_n_s2_m2: 0.5
axes:
  trolley: {}                  # the one-axis keys above
  bridge:
    carriage_mass_kg: 20.0     # the bridge girder
    friction_coulomb_n: 8.0
    friction_xi_m_s: 0.01
    friction_kr_n_s2_m2: 1.0
    kp_n_m: 873.0
    kd_n_s_m: 105.0
    force_limit_n: 200.0
planner:
  kind: sun-fang
  swing_gain: 8.0              # λx = λy; the 3-D analogue of (14): λx > 1/cos²(10°) = 1.031, λy > 1.0154
  swing_limit_deg: 10.0
  reference:
    k1_per_s: 1.2
    k2_per_m: 0.48
    epsilon: 3.5
controller:                    # the trolley's PD; friction feed-forward and velocity estimate: the defaults
  kp_n_m: 250.0                #   (on the planned velocity, by the observer: no force chatter at standstill)
  kd_n_s_m: 30.0
daemon:
  period_s: 0.005
