"""A second, independent set of CANopen slaves for testing the gateway's master (not installed).

Written from the profiles (CiA 301 communication, CiA 402 drive, CiA 406 encoder, CiA 410 inclinometer) and
from what device manuals describe, not from the project's own simulated nodes (`sim_drive/canopen/`) nor
from the master (`cranegw/protocol/canopen/`): its own small CANopen stack (`node.py`: NMT, boot-up,
heartbeat producer and consumer, an expedited SDO server, generic PDO communication and mapping with the
CiA 301 rules, EMCY), its own devices (`devices.py`) with their own EDS files rendered from their object
dictionaries (`dictionary.py`), and the paper's crane underneath (`cranegw.core.physics.CraneModel`:
`crane.py`). `Quirks` switches on what real devices do differently (`VARIANTS`), one variant per way a
master can trip over them.
"""
