# The paper's laboratory crane with a hoist (issue 15): config/paper.yaml's crane and gains (Sun & Fang 2013,
# eq. (46) and Section 4) with the built-in control law, which does not chatter at standstill (docs/CONTROL.md;
# not a Table-I reproduction: that is paper.yaml), and a hoist drive in velocity mode that changes the rope
# between 0.3 and 1.5 m, about 0.4 to 2 times the paper's 0.75 m. The rope starts at the paper's 0.75 m; a move can lift or
# lower it while the trolley travels (`cranegw simulate --config config/hoist.yaml --hoist 0.4`). The hoisting
# benchmark (`python -m bench.hoist`) starts its moves at other lengths within the range. The model, the
# planners' correction and the keys: docs/HOISTING.md. Keys, units and bounds: README.md, "Configuration
# reference".
crane:
  trolley_mass_kg: 7.0
  payload_mass_kg: 1.025
  rope_length_m: 0.75          # the rope at start, m; must lie within the hoist's range below
  suspension_height_m: 2.0     # m, the rope's suspension point above the floor: the hook 0.5 m up at the longest rope
  gravity_m_s2: 9.8
  friction_coulomb_n: 4.4      # fr0
  friction_xi_m_s: 0.01        # ξ
  friction_kr_n_s2_m2: 0.5     # kr
planner:
  kind: sun-fang
  # The paper's λ = 8 at its 0.75 m rope is a damping ratio of λ/(2·√(g·l)) = 1.4754 of the planner's swing
  # loop. Given as that ratio, λ = 2ζ·√(g·l) follows the rope: 5.06 at 0.3 m, 8.00 at 0.75 m, 11.31 at 1.5 m,
  # the same at every length whatever length a move starts from (a swing_gain with the sqrt schedule would
  # be λ = 8 at the start length instead).
  swing_damping: 1.4754
  swing_limit_deg: 10.0        # gain check (14) at the shortest rope: λ = 5.06 > 1/cos(10°) = 1.0154
  # sun-fang-measured's return of its invariant must be slower than λ/g = 1.15 s at the longest rope (λ = 11.31)
  # to be stable (docs/HOISTING.md); the default 1.5 s is.
  invariant_filter_s: 1.5
  hoist_correction_filter_s: 0.3   # s, the low-pass R̄ that takes the rope's positioning offset out of the plan
  reference:                   # the S-curve (47), the paper's
    k1_per_s: 1.2
    k2_per_m: 0.48
    epsilon: 3.5
controller:                    # the paper's PD; friction feed-forward and velocity estimate: the defaults
  kp_n_m: 250.0                #   (on the planned velocity, by the observer: no force chatter at standstill)
  kd_n_s_m: 30.0
  acceleration_feedforward: auto
hoist:
  drive: velocity              # the gateway closes the rope-length loop and commands the rope speed
  rope_length_min_m: 0.3       # m, the upper hoist limit: the payload hangs 0.3 m below the trolley
  rope_length_max_m: 1.5       # m, the lower hoist limit
  speed_m_s: 0.2               # m/s, the rope's S-curve bound kv: 0.8 m in about 6 s, as long as the 0.6 m travel
  accel_m_s2: 0.4              # m/s², its bound ka
  max_speed_m_s: 0.5           # m/s, a hoist-encoder step implying more is implausible
daemon:
  period_s: 0.005
# No-go zones (docs/ZONES.md): boxes from the floor up that the load keeps its margin from (on this one-axis
# crane each spans every y). The 5 cm margin covers the lab payload's own size.
zones:
  - name: fixture              # passing over it needs the hook above 0.75 m (rope ≤ 1.25 m)
    x_m: [0.35, 0.5]
    top_m: 0.7
    margin_m: 0.05
  - name: rack                 # passing over it needs the hook above 0.95 m (rope ≤ 1.05 m)
    x_m: [1.05, 1.2]
    top_m: 0.9
    margin_m: 0.05
