# The paper's crane with a hoist on CANopen: config/canopen.yaml's nodes (the trolley's CiA 402 drive in
# cyclic synchronous torque, node 1; its CiA 406 encoder, node 2; the CiA 410 swing sensor, node 3) and the
# hoist's CiA 402 drive (node 6) in cyclic synchronous velocity (0x6060 = 9: the gateway closes the rope-length
# loop and sends the rope speed as target velocity 0x60FF). The drive's position actual 0x6064 is the rope
# length, its torque actual 0x6077 the rope tension. `hoist.drive: position` runs it in cyclic synchronous
# position instead (0x6060 = 8, target position 0x607A: the drive closes the loop). The EDS paths are relative
# to this file: the simulated nodes' files next to it (config/canopen/); point them at your devices' own EDS
# files. Keys, units and bounds: README.md, "Configuration reference"; the hoist node's objects, modes and
# units: docs/CANOPEN.md, "The hoist".
protocol: canopen
bus:
  interface: socketcan
  channel: can0
  bitrate: 500000
hoist:
  drive: velocity            # CSV; position: CSP
  rope_length_min_m: 0.3
  rope_length_max_m: 1.5
  speed_m_s: 0.2
  accel_m_s2: 0.4
  epsilon: 3.5
  max_speed_m_s: 0.5
  position_gain_per_s: 10.0
  following_error_m: 0.02
  slack_load_fraction: 0.2
  rope_filter_s: 0.05
daemon:
  period_s: 0.005
  tick_source: sync          # SYNC by the kernel's broadcast manager every period; the tick follows it
canopen:
  master_node_id: 127
  heartbeat_ms: 50           # every node's 0x1017; a heartbeat missing for 75 ms faults
  pdo_setup: configure       # or check: the maps were set with the drives' own tools
  sdo_timeout_s: 0.1
  boot_timeout_s: 10.0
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
  trolley_encoder:
    node_id: 2
    eds: canopen/cranegw-encoder-406.eds
    increments_per_m: 100000
  hoist_drive:
    node_id: 6
    eds: canopen/cranegw-hoist-402.eds
    motor: linear            # 0x6076 is the rated force on the rope in mN; rotary: the drum's radius_m, gear_ratio
    increments_per_m: 100000 # 0x6064, 0x607A: increments per m of rope; 0x60FF, 0x606C: increments/s per m/s
    quick_stop_option: 2     # 0x605A: ramp, then Switch on disabled (the brake holds)
    abort_connection_option: 3   # 0x6007: quick stop when the gateway's heartbeat is lost
  swing_sensor:
    node_id: 3
    eds: canopen/cranegw-inclinometer-410.eds
    resolution_mdeg: 10      # 0x6000: the slope 0x6010 counts 0.01°
