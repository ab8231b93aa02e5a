# The paper's crane tuned for settling time by `python -m bench.tune --write config/tuned-fast-settling.yaml`
# (seeded; objective and constraints: bench/tune.py). Worst settling time over the scenarios
# without the gust: 1.20 × the minimum-time bound at its θmax (4.200 s,
# bench.bound); every scenario: docs/BENCHMARKS.md. The S-curve stays within the limits of the paper's
# S-curve on the 0.6 m move; λ = 2ζ·√(g·l) follows the rope length. Keys not given keep the built-in
# values.
planner:
  kind: sun-fang-measured
  swing_damping: 0.8653993404878706
  invariant_filter_s: 1.1339556650295544
  reference:
    kv_m_s: 0.25140989336986735
    ka_m_s2: 0.2528277379369923
    epsilon: 1.2399002207266696
controller:
  acceleration_feedforward: 'on'
