"""`python -m bench`: run every benchmark in one go and rewrite docs/BENCHMARKS.md with their figures.

    .venv/bin/python -m bench [--only NAME ...] [--update] [--no-write]

Each benchmark runs as its own process (so one's threads and garbage do not disturb the next), prints
its figures, goals and the exact command; the document is those outputs under a header naming the
machine and the date. The soaks are not part of this run (they take an hour, or eight: `python -m
bench.soak --duration 3600`, and the memory bound `--duration 28800 --window 3600`); their latest figures,
the RSS growth against its goal (< 5 MB) among them, are kept in their sections ("Soak", "Memory"), as
hand-written sections are. `--only NAME ... --update`
rewrites only those sections of the document and keeps the others (and the header) as they were.

The simulation grids (`DETERMINISTIC`: closed-loop runs of the functional core with seeded noise, the LP
bounds) give the same figures on every machine as long as what they read is the same, and take most of a
full run. A full run reruns them only when their inputs changed: each such section records the SHA-256 of
its inputs (`inputs_key`: every source file of cranegw, sim_drive, devtools and bench, the configs, the
Python, numpy, scipy and cantools versions); a section whose recorded key is the current one is kept as it
was, saying so. `--rerun-all` runs them all the same (the time of such a run is in docs/BENCHMARKS.md).
Needs the `bench` extra (`pip install -e '.[bench]'`: scipy, for the minimum-time bound).
"""

from __future__ import annotations

import argparse
import datetime
import hashlib
import importlib.metadata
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
    ("control_quality", "Control quality and robustness, every planner × scenario (issues 8, 18)", []),
    ("chatter", "Force chatter at standstill: the paper's law beside each remedy (issue 18)", []),
    ("bound", "The minimum-time bound of the paper's move (issue 18)", []),
    ("planner", "Planner + controller tick cost and simulate speed (issue 2)", []),
    ("codec", "Frame codec cost per frame (issue 3)", []),
    ("demo", "Lockstep demo speed (issue 3)", ["--repeats", "3"]),
    ("realtime", "Real time: tick lateness, compute, CPU of `cranegw run` (issues 3, 8)", []),
    ("liveview", "Live view and metrics: tick lateness side by side with them off (issue 16)", ["--seconds", "20"]),
    ("opcua", "OPC UA server: tick lateness side by side with it off (issue 28)", ["--seconds", "20"]),
    ("logging", "MCAP logging: bytes per hour by channel, writer cost (issue 4; the effect on the loop: "
                "real-time section)", ["--seconds", "30"]),
    ("replay", "A one-hour lockstep log and `cranegw replay --json` on it (issue 4)", ["--hours", "0.25"]),
    ("two_axis", "Two axes: every planner over the two-axis crane (issue 14)", []),
    ("hoist", "Hoisting while travelling: every planner against its constant-l self (issue 15)", []),
    ("canopen", "The CANopen path beside the DBC path: demo indices, lockstep speed, real-time compute (issue 13)",
     ["--repeats", "3", "--seconds", "20"]),
    ("manual", "Manual mode: the release test, full speed then the operator lets go (issue 24)", []),
    ("cycles", "Issue 26: cycles over no-go zones", []),
    ("swing_allowance", "The path planner's swing allowance against the simulated swing (issue 26)", []),
    ("anticollision", "ANTICOLLISION: the clearance supervision's cost per tick and zone (issue 26)", []),
    ("commission", "Commissioning: eight plants identified from their own motion, and the move after (issue 27)", []),
    ("startup", "Start-up: the daemon ready after start, the demo's early imports (issue 25)", []),
    ("budget", "The budget guard: per-tick compute, lockstep speed, log size, start-up against their goals "
               "(issue 25)", []),
    ("scene", "The crane in Foxglove's 3D panel: what /scene costs the log and the tick (issue 26)", []),
]
# the benchmarks whose figures follow from their inputs alone (seeded simulations, LPs): no clock, no machine
DETERMINISTIC = ("paper", "control_quality", "chatter", "bound", "two_axis", "hoist", "manual", "cycles", "commission")
INPUTS_NOTE = "Deterministic: rerun when its inputs change; inputs "
KEPT_SECTION = "Soak"
# sections written by hand from runs of their own (their commands inside), kept by a full run
HAND_SECTIONS = ("Side by side with the landed code (issue 15's changes against stop 19)", "Memory",
                 "Issue 25: first wins", "Issue 25: the log's size, its replay and its declared types (branch i25-log)",
                 "Issue 25: the tick's compute and lockstep (branch i25-tick)",
                 "Issue 25: the daemon's shell, start-up, the time of the runs")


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


def inputs_key() -> str:
    """SHA-256 over what the deterministic benchmarks read: the sources, the configs, the numeric libraries."""
    digest = hashlib.sha256()
    files = [p for d in ("cranegw", "sim_drive", "devtools", "bench", "config") for p in (ROOT / d).rglob("*")
             if p.is_file() and "__pycache__" not in p.parts and "node_modules" not in p.parts]
    for path in sorted(files):
        digest.update(str(path.relative_to(ROOT)).encode() + b"\0" + path.read_bytes() + b"\0")
    for package in ("numpy", "scipy", "cantools"):
        try:
            digest.update(f"{package} {importlib.metadata.version(package)}\0".encode())
        except importlib.metadata.PackageNotFoundError:
            digest.update(f"{package} none\0".encode())
    digest.update(sys.version.encode())
    return digest.hexdigest()


def section_of(text: str, title: str) -> str | None:
    """The section of `text` with the same topic as `title`, or None."""
    topic = _topic(title)
    for part in re.split(r"(?m)^(?=## )", text)[1:]:
        if _topic(part.splitlines()[0][3:]) == topic:
            return part.rstrip() + "\n"
    return None


def kept_section(text: str, title: str) -> str | None:
    match = re.search(rf"^## {re.escape(title)}\n.*?(?=^## |\Z)", text, re.S | re.M)
    return match.group(0).rstrip() + "\n" if match else None


def _today() -> str:
    return datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")


def _topic(title: str) -> str:
    """A section's title without its "(issue …)" tail, so that a section keeps its place when the issues it
    serves change."""
    return re.sub(r" \(issues? [^)]*\)$", "", title)


def updated(previous: str, sections: list[str]) -> str:
    """`previous` with the sections of the same topic replaced by `sections`, new ones in BENCHES order."""
    parts = re.split(r"(?m)^(?=## )", previous)
    head, old = parts[0], {_topic(p.splitlines()[0][3:]): p for p in parts[1:]}
    new = {_topic(s.splitlines()[0][3:]): s for s in sections}
    order = [_topic(title) for _, title, _ in BENCHES]
    topics = [t for t in order if t in old or t in new] + [t for t in old if t not in order]
    return head + "".join((new.get(t) or old[t]).rstrip() + "\n\n" for t in topics).rstrip() + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="+", metavar="NAME", help=f"some of: {', '.join(b[0] for b in BENCHES)}")
    parser.add_argument("--no-write", action="store_true", help="print only; leave docs/BENCHMARKS.md alone")
    parser.add_argument("--update", action="store_true", help="with --only: rewrite only those sections")
    parser.add_argument("--rerun-all", action="store_true",
                        help="rerun the deterministic grids even where their inputs are unchanged")
    args = parser.parse_args(argv)
    started = time.perf_counter()
    header = machine()
    previous = DOC.read_text(encoding="utf-8") if DOC.exists() else ""
    key = inputs_key()
    sections = []
    kept = []
    for name, title, extra in BENCHES:
        if args.only and name not in args.only:
            continue
        old = section_of(previous, title) if name in DETERMINISTIC else None
        if old is not None and not args.only and not args.rerun_all and f"{INPUTS_NOTE}`{key}`" in old:
            print(f"== {name} (kept: its inputs are unchanged, {key[:12]}…)\n", flush=True)
            sections.append(old)
            kept.append(name)
            continue
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", f"bench.{name}", *extra], cwd=ROOT, capture_output=True,
                              text=True)
        took = time.perf_counter() - t0
        output = proc.stdout.strip() or "(no output)"
        if proc.returncode != 0:
            output += f"\n\nFAILED (exit {proc.returncode}):\n```\n{proc.stderr.strip()[-3000:]}\n```"
        print(f"== {name} ({took:.0f} s)\n{output}\n", flush=True)
        note = (f" Rewritten on {_today()} by `python -m bench --only {' '.join(args.only)} --update`; the header "
                "is that of the last full run." if args.only and args.update else "")
        inputs = (f" {INPUTS_NOTE}`{key}` (`python -m bench`, bench/__main__.py)." if name in DETERMINISTIC
                  and proc.returncode == 0 else "")
        sections.append(f"## {title}\n\nTook {took:.0f} s.{note}{inputs}\n\n{output}\n")
    total = time.perf_counter() - started
    print(f"all benchmarks: {total:.0f} s")
    if args.only and args.update and not args.no_write:
        DOC.write_text(updated(previous, sections), encoding="utf-8")
        print(f"updated {', '.join(args.only)} in {DOC.relative_to(ROOT)}")
        return 0
    if args.no_write or args.only:
        return 0
    soak = kept_section(previous, KEPT_SECTION) or (f"## {KEPT_SECTION}\n\nNot run yet: "
                                                    "`python -m bench.soak --duration 3600`.\n")
    by_hand = "".join(section + "\n" for title in HAND_SECTIONS if (section := kept_section(previous, title)))
    today = _today()
    DOC.write_text(
        "# Benchmarks\n\n"
        f"Written by `python -m bench` on {today}, in {total:.0f} s (goal, issue 8: the whole run under "
        f"10 minutes → {'met' if total < 600 else 'MISSED'}"
        + (f"; kept, their inputs unchanged: {', '.join(kept)}" if kept else "") + f"), on: {header}.\n"
        "Every figure below comes with the command that produced it; goals are stated as met or MISSED.\n\n"
        + "\n".join(sections) + "\n" + by_hand + soak, encoding="utf-8")
    print(f"wrote {DOC.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
