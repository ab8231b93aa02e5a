"""Figures like the paper's: position (planned and actual), swing angle and force over time."""

from __future__ import annotations

from collections.abc import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np


def plot_run(path: str, time_s: Sequence[float], panels: Sequence[tuple[str, Sequence[tuple[str, Sequence[float]]]]],
             title: str) -> None:
    """One PNG with a panel per (y label, [(legend, values), …]) sharing the time axis."""
    fig, axes = plt.subplots(len(panels), 1, figsize=(8, 2.2 * len(panels) + 0.6), sharex=True)
    axes = np.atleast_1d(axes)
    t = np.asarray(time_s, dtype=float)
    for ax, (label, series) in zip(axes, panels, strict=True):
        for legend, values in series:
            ax.plot(t, np.asarray(values, dtype=float), label=legend, linewidth=1.2)
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
        if len(series) > 1:
            ax.legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("Time [s]")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_simulation(path: str, trace_columns: dict[str, Sequence[float]], title: str) -> None:
    c = trace_columns
    plot_run(path, c["time_s"], [
        ("x [m]", [("actual", c["trolley_position_m"]), ("planned xc", c["planned_position_m"]),
                   ("reference xr", c["reference_position_m"])]),
        ("θ [deg]", [("payload swing", np.degrees(np.asarray(c["swing_angle_rad"], dtype=float)))]),
        ("Fa [N]", [("drive force", c["force_n"])]),
    ], title)


def plot_demo(path: str, records: Sequence[dict], title: str) -> None:
    """The gateway's own view of a move: measured and planned position, measured swing, commanded force."""
    t0 = records[0]["time_s"]
    col = {k: [r[k] for r in records] for k in ("trolley_position_m", "planned_position_m", "reference_position_m",
                                                 "swing_angle_rad", "force_n")}
    plot_run(path, [r["time_s"] - t0 for r in records], [
        ("x [m]", [("encoder", col["trolley_position_m"]), ("planned xc", col["planned_position_m"]),
                   ("reference xr", col["reference_position_m"])]),
        ("θ [deg]", [("swing sensor", np.degrees(np.asarray(col["swing_angle_rad"], dtype=float)))]),
        ("Fa [N]", [("force command", col["force_n"])]),
    ], title)
