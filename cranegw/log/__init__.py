"""The MCAP logs: one file (start/add/finish), message encoding, the rotated set, the sinks the daemon
writes to, the reader, the CAN-frame channel with its python-can plugins, and the daemon's channels."""
