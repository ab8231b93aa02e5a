crane:
  trolley_mass_kg: 2000.0
  payload_mass_kg: 5000.0
  rope_length_m: 12.0
  gravity_m_s2: 9.81
  friction_coulomb_n: 500.0
  friction_xi_m_s: 0.01
  friction_kr_n_s2_m2: 20.0
axes:
  trolley: {}
  bridge:
    carriage_mass_kg: 8000.0
    friction_coulomb_n: 1000.0
    friction_xi_m_s: 0.01
    friction_kr_n_s2_m2: 40.0
    kp_n_m: 33750.0
    kd_n_s_m: 45000.0
    force_limit_n: 20000.0
    travel_min_m: -0.5
    travel_max_m: 25.0
planner:
  kind: sun-fang
  swing_damping: 0.7
  swing_limit_deg: 10.0
  invariant_filter_s: 5.0
  hoist_correction_filter_s: 0.3
  settle_tolerance_m: 0.005
  reference:
    kv_m_s: 1.0
    ka_m_s2: 0.3
    epsilon: 3.5
controller:
  kp_n_m: 15750.0
  kd_n_s_m: 21000.0
  force_limit_n: 10000.0
limits:
  travel_min_m: -0.5
  travel_max_m: 25.0
  max_speed_m_s: 2.0
hoist:
  drive: velocity
  rope_length_min_m: 2.0
  rope_length_max_m: 20.0
  speed_m_s: 0.4
  accel_m_s2: 0.2
  max_speed_m_s: 0.8
  following_error_m: 0.05
sim:
  hoist_accel_limit_m_s2: 0.5
daemon:
  period_s: 0.005
