# A pick-and-place cycle for config/hoist.yaml's crane (the lab crane with its hoist): four entries over its
# two zones, `fixture` (x 0.35 … 0.5 m, top 0.7 m) and `rack` (x 1.05 … 1.2 m, top 0.9 m), each with a margin
# of 5 cm. Every leg that crosses one lifts the hook just above it, travels as soon as the load clears it and
# lowers while approaching (docs/ZONES.md). The file's keys: docs/CYCLES.md.
#   cranegw demo --config config/hoist.yaml --cycle config/cycle-hoist.yaml --json
#   cranegw cycle config/cycle-hoist.yaml            (a running daemon on this crane)
name: lab-pick-and-place
repeat: 1
entries:
  - name: pick
    position_m: {trolley: 0.1}
    hook_height_m: 0.6           # the rope at 1.4 m: the hook near the floor
    dwell_s: 1.0
  - name: drop
    position_m: {trolley: 0.8}   # over the fixture
    hook_height_m: 0.6
    dwell_s: 1.0
  - name: shelf
    position_m: {trolley: 1.5}   # over the rack
    hook_height_m: 0.7
    dwell_s: 1.0
  - name: home
    position_m: {trolley: 0.1}   # back over both
    hook_height_m: 0.8
