# A cycle for config/bridge-hoist.yaml's crane (the lab crane with a bridge and a hoist) over its two zones,
# `fixture` (x 0.35 … 0.5 m, y 0.2 … 0.6 m, top 0.7 m) and `rack` (x 1.05 … 1.2 m, y 0.5 … 1.2 m, top 0.9 m), each
# with a margin of 5 cm. The file's keys: docs/CYCLES.md.
#   cranegw demo --config config/bridge-hoist.yaml --cycle config/cycle-bridge-hoist.yaml --json
name: lab-bridge-pick-and-place
repeat: 1
entries:
  - name: pick
    position_m: {trolley: 0.1, bridge: 0.3}
    hook_height_m: 0.6
    dwell_s: 1.0
  - name: drop
    position_m: {trolley: 0.8, bridge: 0.5}      # across the fixture
    hook_height_m: 0.6
    dwell_s: 1.0
  - name: shelf
    position_m: {trolley: 1.5, bridge: 0.9}      # across the rack
    hook_height_m: 0.7
    dwell_s: 1.0
  - name: home
    position_m: {trolley: 0.1, bridge: 0.3}      # back across both
    hook_height_m: 0.8
