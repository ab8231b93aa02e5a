"""The exit codes of every `cranegw` command, in one place (the README's table is generated from here)."""

from __future__ import annotations

import enum


class ExitCode(enum.IntEnum):
    OK = 0
    FAILED = 1
    USAGE = 2
    REFUSED = 3
    TIMEOUT = 4
    NO_DAEMON = 5
    DAMAGED_LOG = 6
    UNAVAILABLE = 7
    INTERRUPTED = 130   # the shell's 128 + SIGINT

    @property
    def meaning(self) -> str:
        return MEANINGS[self]


MEANINGS = {
    ExitCode.OK: "done (for `move --wait`, `simulate`, `demo`: settled; for `replay --rerun`: every command agrees "
                 "bit for bit)",
    ExitCode.FAILED: "ran but did not succeed: the crane faulted, a move was superseded, a rerun differs, or the "
                     "simulated crane diverged",
    ExitCode.USAGE: "bad arguments or an invalid config (the message names the key, the value and the bound)",
    ExitCode.REFUSED: "the daemon refused the command, or `simulate`/`demo` the move as the daemon does (the reply "
                      "says why; nothing moved)",
    ExitCode.TIMEOUT: "`--wait` ran out of time; `simulate`, `demo`: the move did not settle within `--duration`",
    ExitCode.NO_DAEMON: "no daemon answers on the control socket",
    ExitCode.DAMAGED_LOG: "`replay`: the log is damaged or cut short; every intact chunk was read and the report says "
                          "what was lost (`--allow-damaged`: exit as for an intact log)",
    ExitCode.UNAVAILABLE: "`run` could not take what it serves on at start: the bus, the control socket, the "
                          "metrics, live-view or OPC UA address (in use, or not this host's), the OPC UA users file "
                          "or certificate, or read its zones' state file (damaged: left as it is); `cranegw-hub`: "
                          "its port in use; the message names it",
    ExitCode.INTERRUPTED: "Ctrl-C: the command stopped (`move --wait`: only the waiting; the move goes on, "
                          "`cranegw stop` stops it)",
}


def summary() -> str:
    """One line per code, for `--help`."""
    return "Exit codes:\n" + "\n".join(f"  {code.value}  {code.meaning}" for code in ExitCode)


def markdown() -> str:
    """The README's table."""
    rows = [f"| {code.value} | {code.meaning.replace('|', '/')} |" for code in ExitCode]
    return "\n".join(["| code | meaning |", "|---|---|", *rows]) + "\n"
