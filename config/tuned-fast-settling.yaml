# The paper's crane, tuned for settling time: the same shorter S-curve ramp as tuned-low-swing.yaml and
# a small swing gain λ = 2.25, so that the λ∫θ tail settles ~1 s sooner (4.7–5.3 s in the rope-error,
# payload and noise scenarios) at the price of more swing during the move (θmax 2.2–2.7° instead of
# 1.4–1.5°). The trade-off is measured in docs/BENCHMARKS.md (`python -m bench.control_quality`, "tuned B").
planner:
  kind: sun-fang-measured
  swing_gain: 2.25             # λ; gain check (14): λ > 1/cos(10°) = 1.0154
  reference:
    epsilon: 2.0
controller:
  acceleration_feedforward: "on"
