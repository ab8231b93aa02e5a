"""Figures like the paper's: position (planned and actual), swing angle and force over time."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from cranegw.analysis.simulation import Trace
from cranegw.config import field_name


def plot_run(path: str, time_s: Sequence[float], panels: Sequence[tuple[str, Sequence[tuple[str, Sequence[float]]]]],
             title: str, top_view: Sequence[tuple[str, Sequence[float], Sequence[float]]] = ()) -> None:
    """One PNG with a panel per (y label, [(legend, values), …]) sharing the time axis; with `top_view`
    ([(legend, x, y), …]) a last panel draws those paths in the plane, x and y to the same scale."""
    import matplotlib  # only when a plot is drawn: it is the largest import of a demo's start-up

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = len(panels) + (2 if top_view else 0)
    fig = plt.figure(figsize=(8, 2.2 * rows + 0.6))
    grid = fig.add_gridspec(rows, 1)
    t = np.asarray(time_s, dtype=float)
    first = None
    for row, (label, series) in enumerate(panels):
        ax = fig.add_subplot(grid[row, 0], sharex=first)
        first = first or ax
        for legend, values in series:
            ax.plot(t, np.asarray(values, dtype=float), label=legend, linewidth=1.2)
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
        if len(series) > 1:
            ax.legend(loc="best", fontsize=8)
        if row == len(panels) - 1:
            ax.set_xlabel("Time [s]")
    if top_view:
        ax = fig.add_subplot(grid[len(panels):, 0])
        for legend, xs, ys in top_view:
            ax.plot(np.asarray(xs, dtype=float), np.asarray(ys, dtype=float), label=legend, linewidth=1.2)
        ax.set_xlabel("x (trolley) [m]")
        ax.set_ylabel("y (bridge) [m]")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_motion(path: str, time_s: Sequence[float], column: Callable[[str], Sequence[float]],
                axes: Sequence[str], title: str, rope_length_m: float | np.ndarray, measured: str = "encoder",
                extra: Sequence[tuple[str, Sequence[tuple[str, Sequence[float]]]]] = ()) -> None:
    """Positions (actual, planned xc, reference xr), swing and force of every axis over time, like the
    paper's figures; with two axes also the top view: the planned and the actual path of the trolley, and the
    payload's path. `column(name)` gives a signal by its field name (`cranegw.config.field_name`)."""
    def of(axis: str, key: str) -> np.ndarray:
        return np.asarray(column(field_name(axis, key)), dtype=float)

    one = len(axes) == 1
    label = {"trolley": "x", "bridge": "y"}
    panels = [
        ("x [m]" if one else "x, y [m]", [
            (f"{measured}{'' if one else ' ' + label[a]}", of(a, "trolley_position_m")) for a in axes] + [
            (f"planned {label[a]}c", of(a, "planned_position_m")) for a in axes] + [
            (f"reference {label[a]}r", of(a, "reference_position_m")) for a in axes]),
        ("θ [deg]", [(("payload swing" if measured == "actual" else "swing sensor") + ("" if one else f" θ{label[a]}"),
                      np.degrees(of(a, "swing_angle_rad"))) for a in axes]),
        ("Fa [N]", [(("drive force" if measured == "actual" else "force command") + ("" if one else f" {label[a]}"),
                     of(a, "force_n")) for a in axes]),
        *extra,
    ]
    top_view = ()
    if not one:
        x, y = of("trolley", "trolley_position_m"), of("bridge", "trolley_position_m")
        tx, ty = of("trolley", "swing_angle_rad"), of("bridge", "swing_angle_rad")
        top_view = (("planned path", of("trolley", "planned_position_m"), of("bridge", "planned_position_m")),
                    ("trolley", x, y),
                    ("payload", x + rope_length_m * np.sin(tx) * np.cos(ty), y + rope_length_m * np.sin(ty)))
    plot_run(path, time_s, panels, title, top_view)


def _rope_panel(column: Callable[[str], Sequence[float]], measured: str
                ) -> tuple[str, Sequence[tuple[str, Sequence[float]]]]:
    return ("l [m]", [(f"rope length ({measured})", column("rope_length_m")),
                      ("planned rope length", column("planned_rope_length_m"))])


def plot_simulation(path: str, trace: Trace, rope_length_m: float, title: str) -> None:
    """A simulated move; with a hoist a rope panel too, and the payload drawn on the rope as it was."""
    t = trace.columns["time_s"]
    column = trace.columns.__getitem__
    extra = [_rope_panel(column, "actual")] if trace.hoist else []
    rope = np.asarray(column("rope_length_m")) if trace.hoist else rope_length_m
    plot_motion(path, t, column, trace.axes, title, rope, measured="actual", extra=extra)


def plot_demo(path: str, records: Sequence[dict], axes: Sequence[str], rope_length_m: float, title: str,
              extra: Sequence[tuple[str, Sequence[tuple[str, Sequence[float]]]]] = ()) -> None:
    """The gateway's own view of a move from its tick records: measured and planned positions, measured swing,
    commanded forces; with a hoist the measured and planned rope length; `extra` panels after those."""
    t0 = records[0]["time_s"]

    def column(key: str) -> list[float]:
        return [r[key] for r in records]

    hoisting = "rope_length_m" in records[0]
    panels = [_rope_panel(column, "hoist encoder")] if hoisting else []
    rope = np.asarray(column("rope_length_m")) if hoisting else rope_length_m
    plot_motion(path, [r["time_s"] - t0 for r in records], column, axes, title, rope, extra=[*panels, *extra])
