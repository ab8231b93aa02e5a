# A cycle for the industrial crane (config/industrial.yaml: 24 m suspension height, two axes, a 2 … 20 m hoist)
# over its two zones, `machine-row` (x 6 … 8 m, top 6 m) and `coil-stack` (x 13 … 15.5 m, top 10 m), each with a
# margin of 0.5 m. The legs that cross one lift just above it and lower while approaching (docs/ZONES.md). The
# file's keys: docs/CYCLES.md.
#   cranegw demo --config config/industrial.yaml --cycle config/cycle-industrial.yaml --json
name: bay-pick-and-place
repeat: 1
entries:
  - name: pick
    position_m: {trolley: 2.0, bridge: 3.0}
    hook_height_m: 5.0           # the rope at 19 m
    dwell_s: 2.0
  - name: machine
    position_m: {trolley: 10.0, bridge: 6.0}    # beyond the machine row
    hook_height_m: 5.0
    dwell_s: 2.0
  - name: store
    position_m: {trolley: 18.0, bridge: 8.0}    # beyond the coil stack
    hook_height_m: 6.0
    dwell_s: 2.0
  - name: home
    position_m: {trolley: 2.0, bridge: 3.0}     # back over both
    hook_height_m: 8.0
