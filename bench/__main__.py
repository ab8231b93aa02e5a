"""`python -m bench`: run every benchmark in one go and rewrite docs/BENCHMARKS.md with their figures.

    .venv/bin/python -m bench [--only NAME ...] [--no-write]

Each benchmark runs as its own process (so one's threads and garbage do not disturb the next), prints
its figures, goals and the exact command; the document is those outputs under a header naming the
machine and the date. The one-hour soak (`python -m bench.soak --duration 3600`) is not part of this
run (it takes an hour); its latest figures are kept in their own section.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import re
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "BENCHMARKS.md"

BENCHES: list[tuple[str, str, list[str]]] = [
    ("paper", "The paper's move: every planner, kinematic and closed loop, beside Table I (issue 2)", []),
    ("control_quality", "Control quality and robustness, every planner × scenario (issue 8)", []),
    ("planner", "Planner + controller tick cost and simulate speed (issue 2)", []),
    ("codec", "Frame codec cost per frame (issue 3)", []),
    ("demo", "Lockstep demo speed (issue 3)", []),
    ("realtime", "Real time: tick lateness, compute, CPU of `cranegw run` (issues 3, 8)", []),
    ("logging", "MCAP logging: bytes per hour by channel, writer cost (issue 4; the effect on the loop: "
                "real-time section)", []),
    ("replay", "A one-hour lockstep log and `cranegw replay --json` on it (issue 4)", []),
    ("canopen", "The CANopen path beside the DBC path: demo indices, lockstep speed, real-time compute (issue 13)",
     []),
]
KEPT_SECTION = "Soak"


def machine() -> str:
    cpu = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return (f"{cpu}, {os.cpu_count()} cores, Linux {platform.release()}, Python {platform.python_version()}, "
            f"load average at start {os.getloadavg()[0]:.2f} (a shared machine: medians and p99 over many "
            "samples; ratios measured in one run)")


def kept_section(text: str, title: str) -> str | None:
    match = re.search(rf"^## {re.escape(title)}\n.*?(?=^## |\Z)", text, re.S | re.M)
    return match.group(0).rstrip() + "\n" if match else None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="+", metavar="NAME", help=f"some of: {', '.join(b[0] for b in BENCHES)}")
    parser.add_argument("--no-write", action="store_true", help="print only; leave docs/BENCHMARKS.md alone")
    args = parser.parse_args(argv)
    started = time.perf_counter()
    header = machine()
    sections = []
    for name, title, extra in BENCHES:
        if args.only and name not in args.only:
            continue
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", f"bench.{name}", *extra], cwd=ROOT, capture_output=True,
                              text=True)
        took = time.perf_counter() - t0
        output = proc.stdout.strip() or "(no output)"
        if proc.returncode != 0:
            output += f"\n\nFAILED (exit {proc.returncode}):\n```\n{proc.stderr.strip()[-3000:]}\n```"
        print(f"== {name} ({took:.0f} s)\n{output}\n", flush=True)
        sections.append(f"## {title}\n\nTook {took:.0f} s.\n\n{output}\n")
    total = time.perf_counter() - started
    print(f"all benchmarks: {total:.0f} s")
    if args.no_write or args.only:
        return 0
    previous = DOC.read_text(encoding="utf-8") if DOC.exists() else ""
    soak = kept_section(previous, KEPT_SECTION) or (f"## {KEPT_SECTION}\n\nNot run yet: "
                                                    "`python -m bench.soak --duration 3600`.\n")
    today = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    DOC.write_text(
        "# Benchmarks\n\n"
        f"Written by `python -m bench` on {today}, in {total:.0f} s (goal, issue 8: the whole run under "
        f"10 minutes → {'met' if total < 600 else 'MISSED'}), on: {header}.\n"
        "Every figure below comes with the command that produced it; goals are stated as met or MISSED.\n\n"
        + "\n".join(sections) + "\n" + soak, encoding="utf-8")
    print(f"wrote {DOC.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
