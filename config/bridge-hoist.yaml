# The laboratory crane with a bridge and a hoist: config/two-axis.yaml's crane (the paper's trolley, x, on a
# 20 kg bridge girder, y) with config/hoist.yaml's hoist (velocity mode, rope 0.3–1.5 m) and its gains: the
# planner's damping ratio ζ = 1.4754 (λ = 8 at the paper's 0.75 m rope, 2ζ·√(g·l) at every length), the
# built-in control law. Two no-go zones on the floor below (docs/ZONES.md): an automatic move plans one path
# for the trolley, the bridge and the hoist over them (`cranegw move 1.5 1.0 --hoist 1.2`). Keys, units and
# bounds: README.md, "Configuration reference"; hoisting: docs/HOISTING.md.
crane:
  trolley_mass_kg: 7.0
  payload_mass_kg: 1.025
  rope_length_m: 0.75          # the rope at start, m; must lie within the hoist's range below
  suspension_height_m: 2.0     # m, the rope's suspension point above the floor: the hook 0.5 m up at the longest rope
  gravity_m_s2: 9.8
  friction_coulomb_n: 4.4
  friction_xi_m_s: 0.01
  friction_kr_n_s2_m2: 0.5
axes:
  trolley: {}                  # the one-axis keys above
  bridge:                      # config/two-axis.yaml's bridge
    carriage_mass_kg: 20.0
    friction_coulomb_n: 8.0
    friction_xi_m_s: 0.01
    friction_kr_n_s2_m2: 1.0
    kp_n_m: 873.0
    kd_n_s_m: 105.0
    force_limit_n: 200.0
planner:
  kind: sun-fang
  swing_damping: 1.4754        # λ = 2ζ·√(g·l): 5.06 at 0.3 m, 8.00 at 0.75 m, 11.31 at 1.5 m
  swing_limit_deg: 10.0        # the 3-D analogue of (14) at the shortest rope: λ = 5.06 > 1/cos²(10°) = 1.031
  invariant_filter_s: 1.5      # sun-fang-measured: must exceed λ/g = 1.15 s at the longest rope
  hoist_correction_filter_s: 0.3
  reference:                   # the S-curve (47), the paper's
    k1_per_s: 1.2
    k2_per_m: 0.48
    epsilon: 3.5
controller:                    # the trolley's PD; friction feed-forward and velocity estimate: the defaults
  kp_n_m: 250.0
  kd_n_s_m: 30.0
hoist:                         # config/hoist.yaml's hoist
  drive: velocity
  rope_length_min_m: 0.3
  rope_length_max_m: 1.5
  speed_m_s: 0.2
  accel_m_s2: 0.4
  max_speed_m_s: 0.5
daemon:
  period_s: 0.005
# Boxes from the floor up that the load keeps its margin from (docs/ZONES.md); the 5 cm margin covers the lab
# payload's own size.
zones:
  - name: fixture              # passing over it needs the hook above 0.75 m (rope ≤ 1.25 m)
    x_m: [0.35, 0.5]
    y_m: [0.2, 0.6]
    top_m: 0.7
    margin_m: 0.05
  - name: rack                 # passing over it needs the hook above 0.95 m (rope ≤ 1.05 m)
    x_m: [1.05, 1.2]
    y_m: [0.5, 1.2]
    top_m: 0.9
    margin_m: 0.05
