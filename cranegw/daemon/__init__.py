"""The daemon: the shell that runs the gateway on a bus, with its log, control socket and systemd."""
