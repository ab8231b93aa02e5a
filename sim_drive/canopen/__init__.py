"""Simulated CANopen nodes on python canopen's LocalNode: a CiA 402 drive in cyclic synchronous torque that
drives the crane model, a CiA 406 encoder and a CiA 410 swing sensor (see `crane.CanopenCrane`)."""
