"""The `cranegw` command line: simulate, run, demo, replay, the operator commands and config check."""
