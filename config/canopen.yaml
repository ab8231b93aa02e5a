# The paper's crane on CANopen: a CiA 402 drive in cyclic synchronous torque (node 1), a CiA 406 encoder
# (node 2) and a CiA 410 swing sensor (node 3) on can0, the gateway their NMT master (node 127). The EDS
# paths are relative to this file: the simulated nodes' files next to it (config/canopen/); point them at
# your devices' own EDS files. Keys, units and bounds: README.md, "Configuration reference"; the objects,
# PDO maps, boot and what to set on a real drive: docs/CANOPEN.md.
protocol: canopen
bus:
  interface: socketcan
  channel: can0
  bitrate: 500000
daemon:
  period_s: 0.005
  tick_source: sync          # SYNC by the kernel's broadcast manager every period; the tick follows it
canopen:
  master_node_id: 127
  heartbeat_ms: 50           # every node's 0x1017; a heartbeat missing for 75 ms faults
  pdo_setup: configure       # or check: the maps were set with the drive's own tool
  sdo_timeout_s: 0.1
  boot_timeout_s: 10.0       # no boot-up by then: NMT reset communication again, boot_retries times, then wait
  boot_retries: 2
  state_timeout_s: 0.5
  tpdo_missing_fault_after: 1
  trolley_drive:
    node_id: 1
    eds: canopen/cranegw-drive-402.eds
    motor: linear            # 0x6076 is the rated force in mN; rotary: radius_m, gear_ratio, efficiency
    increments_per_m: 100000
    quick_stop_option: 2     # 0x605A: ramp, then Switch on disabled
    abort_connection_option: 3   # 0x6007: quick stop when the gateway's heartbeat is lost
    mode_timeout_s: 0.5      # 0x6061 read again until it shows the mode written, this long
    fault_reset_hold_s: 0.0  # bit 7 held high at least this long on a fault reset (0: until the drive confirms)
  trolley_encoder:
    node_id: 2
    eds: canopen/cranegw-encoder-406.eds
    increments_per_m: 100000
    position_offset_m: 0.0   # the axis position where 0x6004 reads 0
  swing_sensor:
    node_id: 3
    eds: canopen/cranegw-inclinometer-410.eds
    resolution_mdeg: 10      # 0x6000: the slope 0x6010 counts 0.01°
