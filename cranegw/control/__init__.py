"""Operator control: the command list, the control socket's wire protocol, its server and its client."""
