# An industrial overhead crane with a hoist (issue 15): 5 t on a 2–20 m rope, a trolley of 2 t on a bridge of
# 8 t, 25 m of travel on each axis. Not a particular crane: sizes typical of a 5 t workshop crane, chosen so
# that the benchmark (`python -m bench.hoist`) has a crane far from the laboratory one (a rope 13 times
# longer, a payload about 4900 times heavier, swing periods of 2.8–9.0 s). The planners and the PD are the
# project's; only the gains are scaled to this crane, as below. With the bridge entry this is a two-axis crane
# (`cranegw move 20 10 --hoist 4`); the benchmark's one-axis runs drop it and move the trolley alone.
# Keys, units and bounds: README.md, "Configuration reference"; the hoisting model: docs/HOISTING.md.
crane:
  trolley_mass_kg: 2000.0
  payload_mass_kg: 5000.0
  rope_length_m: 12.0          # the rope at start, m (the benchmark sets its own start lengths)
  suspension_height_m: 24.0    # m, the rope's suspension point above the floor: the hook 4 m up at the longest rope
  gravity_m_s2: 9.81
  # rolling resistance of steel wheels: about 0.7 % of the weight of trolley and payload (7 t · g = 68.7 kN)
  friction_coulomb_n: 500.0
  friction_xi_m_s: 0.01
  friction_kr_n_s2_m2: 20.0    # 20 N at 1 m/s
axes:
  trolley: {}                  # the one-axis keys
  bridge:
    carriage_mass_kg: 8000.0   # the girders and end carriages; its drive moves 8 + 2 + 5 = 15 t
    friction_coulomb_n: 1000.0 # about 0.7 % of 15 t · g
    friction_xi_m_s: 0.01
    friction_kr_n_s2_m2: 40.0
    kp_n_m: 33750.0            # the trolley's PD scaled with the moved mass, 15 t / 7 t
    kd_n_s_m: 45000.0
    force_limit_n: 12000.0     # 15 t · 0.3 m/s² = 4.5 kN plus friction, with margin for the PD
    travel_min_m: -0.5
    travel_max_m: 25.0
planner:
  kind: sun-fang
  # λ = 2ζ·√(g·l): 6.20 at 2 m, 15.19 at 12 m, 19.61 at 20 m. Lower than the lab's ζ = 1.48: the
  # swing-elimination part moves the trolley by ẋe = λ·θ, which at a 20 m rope and ζ = 1.48 would be as fast
  # as the travel itself, and with ζ = 1 (λ = 26.6 at 18 m) sun-fang-measured's constant-l run saturated the
  # trolley drive through the slow PD below. ζ = 0.7 keeps the trolley within 5 % of kv.
  swing_damping: 0.7
  swing_limit_deg: 10.0        # gain check at the shortest rope: λ = 6.20 > 1/cos²(10°) = 1.031 (two axes)
  invariant_filter_s: 5.0      # sun-fang-measured: must exceed λ/g = 2.0 s at 20 m (docs/HOISTING.md)
  hoist_correction_filter_s: 0.3
  settle_tolerance_m: 0.005    # m: a 5 t crane is settled within 5 mm (the lab: 1 mm)
  reference:                   # the S-curve (47) from its bounds: 20 m in about 32 s
    kv_m_s: 1.0
    ka_m_s2: 0.3
    epsilon: 3.5
controller:
  # PD on the moved mass M + m = 7 t with a bandwidth ω = 1.5 rad/s, critically damped: kp = (M + m)·ω²,
  # kd = 2·ζ·ω·(M + m) with ζ = 1: slower than the swing of the shortest rope (2.2 rad/s at 2 m).
  kp_n_m: 15750.0
  kd_n_s_m: 21000.0
  force_limit_n: 6000.0        # 7 t · 0.3 m/s² = 2.1 kN plus friction, with margin for the PD
limits:
  travel_min_m: -0.5           # m: a margin below the start at 0 m (the lab has −0.1 m)
  travel_max_m: 25.0
  max_speed_m_s: 2.0           # an encoder step implying more is implausible
  rated_speed_m_s: 1.0         # manual mode's full deflection: 60 m/min on either axis
  zone_tolerance_m: 0.05       # anticollision: the swing sensor's 0.1° at the 18 m rope is 31 mm (docs/ZONES.md)
manual:                        # the manual reference: 0.3 m/s² as the S-curve's ka, reached in 1 s
  accel_m_s2: 0.3
  jerk_m_s3: 0.3
  # it stops 0.1 m inside a soft limit: the 7 t trolley's following error under this slow PD, and with
  # sun-fang-measured the plan's λ·θ around a parked reference while the load still sways (docs/CONTROL.md)
  limit_margin_m: 0.1
hoist:
  drive: velocity              # the gateway closes the rope-length loop and commands the rope speed
  rope_length_min_m: 2.0       # m, the upper hoist limit
  rope_length_max_m: 20.0      # m, the lower hoist limit
  speed_m_s: 0.4               # m/s (24 m/min), the rope's S-curve bound: 14 m in about 42 s
  accel_m_s2: 0.2              # m/s²
  max_speed_m_s: 0.8           # a hoist-encoder step implying more is implausible
  following_error_m: 0.05      # m: |planned − measured rope| beyond this faults
sim:
  hoist_accel_limit_m_s2: 0.5  # the simulated hoist drive's own limit, above the plan's 0.2 m/s²
daemon:
  period_s: 0.005
# No-go zones (docs/ZONES.md): boxes from the floor up that the load keeps its margin from; without y_m a zone
# spans the whole bay (so they hold for the one-axis runs too). The margin of 0.5 m covers half the width of a
# 5 t load on its sling.
zones:
  - name: machine-row          # a row of machine tools across the bay
    x_m: [6.0, 8.0]
    top_m: 6.0
    margin_m: 0.5
  - name: coil-stack           # stacked coils: passing over them needs the hook above 10.5 m (rope ≤ 13.5 m)
    x_m: [13.0, 15.5]
    top_m: 10.0
    margin_m: 0.5
canopen:                       # with `--protocol canopen`: geared motors, their 0x6076 the rated torque in mNm
  # The shipped EDS rate the travel drives 20 N·m and the hoist 50 N·m; 0x6071/0x6077 are ‰ of that in an
  # INTEGER16 (at most 32 767 ‰). Through a 0.3 m wheel (or drum) and a 20:1 gear at η = 0.9 a ‰ is 1.2 N (3 N
  # on the hoist), so the 12 kN bridge, the 6 kN trolley and the 49 kN of the 5 t load on the rope fit; read as
  # linear motors rated 20 N and 50 N, every force was capped at 0.66 kN and 1.6 kN.
  trolley_drive: {motor: rotary, radius_m: 0.3, gear_ratio: 20.0, efficiency: 0.9}
  bridge_drive: {motor: rotary, radius_m: 0.3, gear_ratio: 20.0, efficiency: 0.9}
  hoist_drive: {motor: rotary, radius_m: 0.3, gear_ratio: 20.0, efficiency: 0.9}
