"""The shell's edges: the CAN bus, the clock, the periodic ticker, tick sources, the loopback hub, logging."""
