# The paper's crane and gains: Sun & Fang (2013), eq. (46) and Section 4, with the paper's own control law:
# friction feed-forward on the measured velocity from a filtered difference of encoder positions (and, for
# sun-fang-measured, the swing angle as measured). This file reproduces the Table-I figures of
# docs/BENCHMARKS.md ("The paper's move"). The built-in defaults are the same crane and gains with the
# feed-forward on the planned velocity, a velocity observer and the swing angle fused with its rate, which
# do not chatter at standstill (docs/CONTROL.md). Keys, units and bounds: README.md, "Configuration reference".
crane:
  trolley_mass_kg: 7.0
  payload_mass_kg: 1.025
  rope_length_m: 0.75
  gravity_m_s2: 9.8
  friction_coulomb_n: 4.4      # fr0
  friction_xi_m_s: 0.01        # ξ
  friction_kr_n_s2_m2: 0.5     # kr
planner:
  kind: sun-fang
  swing_gain: 8.0              # λ
  swing_limit_deg: 10.0        # gain check (14): λ > 1/cos(10°) = 1.0154
  swing_angle_filter_s: 0.0    # sun-fang-measured: the measured swing angle as it is
  reference:                   # the S-curve (47)
    k1_per_s: 1.2
    k2_per_m: 0.48
    epsilon: 3.5
controller:
  kp_n_m: 250.0
  kd_n_s_m: 30.0
  friction_compensation: measured   # fr0·tanh(ẋ/ξ) − kr·|ẋ|·ẋ on the measured ẋ, as in the paper
  velocity_estimator: difference    # ẋ: backward difference through a 10 ms low-pass
  acceleration_feedforward: auto
daemon:
  period_s: 0.005
