"""The CANopen protocol: the gateway as NMT master and SYNC producer of a CiA 402 drive (cyclic synchronous
torque), a CiA 406 encoder and a CiA 410 swing sensor (docs/CANOPEN.md)."""
