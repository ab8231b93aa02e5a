# The paper's crane, its S-curve (47) tuned for the Table-I comparison: a shorter ramp (ε) and λ = 6
# keep the swing during the move low (θmax 1.5°) and settle in 5.5–5.8 s (the gust: 10.4 s); with acceleration
# feed-forward it beats both rows of the paper's Table I on every index (docs/BENCHMARKS.md,
# `python -m bench.control_quality`, "tuned low swing"). Keys not given keep the built-in (paper) values.
planner:
  kind: sun-fang-measured
  swing_gain: 6.0              # λ; gain check (14): λ > 1/cos(10°) = 1.0154
  reference:
    epsilon: 2.0
controller:
  acceleration_feedforward: "on"
