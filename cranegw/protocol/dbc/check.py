"""`cranegw config check` for the DBC protocol: the DBC, the mapping, and the ranges the crane needs."""

from __future__ import annotations

import math

from cranegw.config import Config, axis_names
from cranegw.protocol.dbc.layout import build_layouts, format_number


def mapping_problems(cfg: Config) -> list[str]:
    """Every problem of the DBC, the mapping, and the ranges the configured crane needs, one per line
    (empty when all is well); for `cranegw config check`."""
    problems: list[str] = []
    layouts = build_layouts(cfg.frames, problems, len(axis_names(cfg)) == 2, cfg.hoist.drive != "none")
    lim = cfg.limits
    needs = [
        ("encoder", "trolley_position_m", lim.travel_min_m, lim.travel_max_m,
         "limits.travel_min_m … travel_max_m"),
        ("command", "force_n", -cfg.controller.force_limit_n, cfg.controller.force_limit_n,
         "± controller.force_limit_n"),
        ("status", "actual_force_n", -cfg.controller.force_limit_n, cfg.controller.force_limit_n,
         "± controller.force_limit_n"),
        ("swing", "swing_angle_rad", -math.radians(lim.swing_max_deg), math.radians(lim.swing_max_deg),
         "± limits.swing_max_deg"),
    ]
    if cfg.hoist.drive != "none":
        h = cfg.hoist
        needs.append(("hoist_encoder", "rope_length_m", h.rope_length_min_m, h.rope_length_max_m,
                      "hoist.rope_length_min_m … rope_length_max_m"))
        setpoint = (-h.max_speed_m_s, h.max_speed_m_s) if h.drive == "velocity" else (h.rope_length_min_m,
                                                                                     h.rope_length_max_m)
        needs.append(("hoist_command", "hoist_setpoint", *setpoint, f"the hoist's {h.drive} setpoint range"))
    for role, quantity, lo, hi, what in needs:
        lay = layouts.get(role)
        field = next((f for f in lay.fields if f.quantity == quantity), None) if lay else None
        if field is not None and not (field.lo <= lo and hi <= field.hi):
            problems.append(f"frames.roles.{role}.signals.{quantity} = {field.signal!r}: carries "
                            f"{format_number(field.lo)} … {format_number(field.hi)} {field.unit}, the config needs "
                            f"{format_number(lo)} … {format_number(hi)} ({what})")
    return problems
