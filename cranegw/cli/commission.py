"""`cranegw commission`: drive a running daemon's commissioning through the control socket and write its result.

The daemon runs the identification itself (`cranegw.gateway.commission`); this command checks the plan with
the daemon (a dry run), asks for confirmation (unless --yes), starts it, follows its progress in `status`,
and writes into --out the identified config (`crane.yaml`: the daemon's config with only the identified keys
changed, each with its fit quality in a comment) and a Markdown report with a plot of each fit beside it.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import yaml

from cranegw.cli.exitcodes import ExitCode
from cranegw.config import Config, config_to_mapping, load_config

POLL_S = 0.2


def _rounded(value: float) -> float:
    return float(f"{value:.6g}")


def identified_config_text(base_path: str | None, identified: dict[str, dict[str, Any]]) -> str:
    """The config file that commissioning writes: the base config file's keys (the built-in defaults' full set
    without one) with the identified keys replaced, each followed by a comment with its 95 % interval and fit."""
    if base_path is not None:
        data = yaml.safe_load(Path(base_path).read_text()) or {}
        source = base_path
    else:
        data = config_to_mapping(Config())
        source = "the built-in defaults"
    for key, entry in identified.items():
        section, leaf = key.split(".")
        data.setdefault(section, {})[leaf] = _rounded(entry["value"])
    lines = [f"# written by `cranegw commission`: {source} with the identified keys (marked) changed, nothing else",
             "# (comments of the original are not kept); the 95 % interval and the fit follow each value"]
    section = None
    for line in yaml.safe_dump(data, sort_keys=False, allow_unicode=True).splitlines():
        if line and not line.startswith(" "):
            section = line.split(":")[0]
        key = f"{section}.{line.strip().split(':')[0]}" if line.startswith("  ") and not line.startswith("   ") \
            else None
        entry = identified.get(key) if key else None
        if entry is not None:
            line += f"  # identified: ±{entry['ci95']:.3g} {entry['unit']} (95 %), {entry['fit']}"
        lines.append(line)
    return "\n".join(lines) + "\n"


def write_results(out_dir: str | Path, base_path: str | None, result: dict[str, Any],
                  validation: dict[str, Any] | None = None) -> dict[str, str]:
    """crane.yaml, report.md and its plots in `out_dir`; the paths written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    identified = result["identified"]
    config_path = out / "crane.yaml"
    config_path.write_text(identified_config_text(base_path, identified))
    load_config(config_path)          # what it wrote must load as it is: a bad value is an error here, not later

    swing = result["swing"]
    fig, ax = plt.subplots(figsize=(8, 3))
    ax.plot(swing["times_s"], swing["angles_deg"], lw=0.8, label="measured (zero taken off)")
    omega, zeta = swing["omega_n_rad_s"], swing["damping_ratio"]
    envelope = [swing["amplitude_deg"] * math.exp(-zeta * omega * t) for t in swing["times_s"]]
    ax.plot(swing["times_s"], envelope, "k--", lw=0.8, label=f"fit envelope, ζ = {zeta:.4f}")
    ax.plot(swing["times_s"], [-e for e in envelope], "k--", lw=0.8)
    ax.set(xlabel="t (s)", ylabel="θ (°)", title=f"free swing: ω = {omega:.4f} rad/s, "
           f"l_eff = {swing['l_eff_m']:.4f} m")
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    swing_png = out / "swing.png"
    fig.savefig(swing_png, dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 3.5))
    points = result["friction_points"]
    ax.plot([p["speed_m_s"] for p in points], [p["force_n"] for p in points], "o", label="segments at constant speed")
    fr0, kr = identified["crane.friction_coulomb_n"]["value"], identified["crane.friction_kr_n_s2_m2"]["value"]
    xi = result["friction_xi_m_s"]
    top = max(abs(p["speed_m_s"]) for p in points) * 1.1 if points else 0.3
    speeds = [top * (k / 100.0 - 1.0) for k in range(201)]
    ax.plot(speeds, [fr0 * math.tanh(v / xi) - kr * abs(v) * v for v in speeds], "k-", lw=0.8,
            label=f"fit: {fr0:.3f}·tanh(ẋ/{xi:g}) − {kr:.3f}·|ẋ|·ẋ")
    ax.set(xlabel="ẋ (m/s)", ylabel="friction (N)", title="girder friction")
    ax.legend(fontsize=8)
    fig.tight_layout()
    friction_png = out / "friction.png"
    fig.savefig(friction_png, dpi=110)
    plt.close(fig)

    base = load_config(base_path) if base_path else Config()
    report = out / "report.md"
    report.write_text(_report(result, base, validation))
    return {"config": str(config_path), "report": str(report), "swing_plot": str(swing_png),
            "friction_plot": str(friction_png)}


def _report(result: dict[str, Any], base: Config, validation: dict[str, Any] | None) -> str:
    rest = result["rest"]
    rows = []
    for key, entry in result["identified"].items():
        section, leaf = key.split(".")
        before = getattr(getattr(base, section), leaf)
        rows.append(f"| `{key}` | {before:.6g} | {entry['value']:.6g} | ±{entry['ci95']:.3g} {entry['unit']} | "
                    f"{entry['fit']} |")
    total = result["total_mass_kg"]
    lines = [
        "# Commissioning report", "",
        f"Range {result['range_m'][0]:g} … {result['range_m'][1]:g} m, speeds "
        + ", ".join(f"{v:+.3f}" for v in result["speeds_m_s"]) + f" m/s (cap {result['speed_cap']:g} of rated); "
        f"{result['crane_time_s']:.1f} s of crane time.", "",
        "| key | before | identified | 95 % interval | fit |", "|---|---|---|---|---|", *rows, "",
        f"- M + m = {total['value']:.4f} ± {total['ci95']:.3g} kg (95 %)",
        f"- swing sensor noise {rest['swing_noise_deg']:.4f}° (one reading), encoder noise "
        f"{rest['position_noise_m']:.2e} m",
        f"- free swing: ω_n = {result['swing']['omega_n_rad_s']:.4f} rad/s, damping ratio "
        f"{result['swing']['damping_ratio']:.4f}, amplitude {result['swing']['amplitude_deg']:.2f}°",
        f"- a second frequency in the swing (a double pendulum's second mode, the hook and the load on its rigging; "
        f"or the trolley's own loop under a heavy load): {_second(result['swing'])}",
        f"- encoder scale against the drive's own position (CiA 402 0x6064): {_scale(result.get('scale'))}",
        f"- friction ξ = {result['friction_xi_m_s']:g} m/s kept (not identifiable from speeds far above it)", "",
        "![free swing](swing.png)", "", "![friction](friction.png)", "",
    ]
    if validation:
        lines += ["## Validation move", "", "| | " + " | ".join(validation) + " |",
                  "|---|" + "---|" * len(validation)]
        for index in ("ts_s", "theta_max_deg", "residual_swing_deg", "final_error_m"):
            cells = [_cell(v.get(index)) for v in validation.values()]
            lines.append(f"| {index} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def _scale(scale: dict[str, Any] | None) -> str:
    if scale is None:
        return "not checked (the protocol reports no drive position)"
    return f"ratio {scale['ratio']:.5f} over {scale['encoder_m']:.4f} m"


def _second(swing: dict[str, Any]) -> str:
    if swing.get("second_omega_rad_s") is None:
        return "none in the spectrum"
    return (f"{swing['second_omega_rad_s']:.3f} rad/s, amplitude {swing['second_relative_amplitude']:.3f} of the "
            "primary's at the swing sensor")


def _cell(value: Any) -> str:
    return "–" if value is None else f"{value:.4g}"


def cmd_commission(args: argparse.Namespace, client: Any) -> int:
    """`cranegw commission` against the daemon behind `client` (a ControlClient)."""
    if args.validate is not None:
        return cmd_validate(args, client)
    if args.to is not None:
        print("cranegw: --to is the validation move's target: give it with --validate FILE", file=sys.stderr)
        return ExitCode.USAGE
    status = client.request("status")
    position = status.get("trolley_position_m")
    if args.range is None:
        if position is None:
            print("cranegw: the trolley's position is unknown: give --range A B", file=sys.stderr)
            return ExitCode.USAGE
        bounds = [position - 0.5, position + 0.5]
    else:
        bounds = list(args.range)
    target = {"range": bounds, "speed_cap": args.speed_cap}
    plan = client.request("commission", {**target, "dry_run": True})
    if not plan["ok"]:
        print(f"cranegw: refused: {plan.get('error')}", file=sys.stderr)
        return ExitCode.REFUSED
    print(plan["message"])
    if not args.yes:
        if not sys.stdin.isatty():
            print("cranegw: commissioning moves the crane: confirm with --yes (no terminal to ask on)",
                  file=sys.stderr)
            return ExitCode.USAGE
        answer = input(f"The crane will move within {bounds[0]:g} … {bounds[1]:g} m at up to "
                       f"{max(abs(v) for v in plan['speeds_m_s']):.3f} m/s. Start? [y/N] ")
        if answer.strip().lower() not in ("y", "yes"):
            print("cranegw: not started")
            return ExitCode.OK
    result = _run(client, target, _follow, "commissioning failed")
    if isinstance(result, ExitCode):
        return result
    paths = write_results(args.out, args.config, result)
    for what, path in paths.items():
        print(f"  {what}: {path}")
    print(f"validation: restart the daemon with `cranegw run --config {paths['config']}`, then "
          f"`cranegw commission --validate {paths['config']} --to X`")
    return ExitCode.OK


def _confirm(args: argparse.Namespace, question: str) -> bool | None:
    """True to go on, False when the operator said no, None when there is no terminal to ask on."""
    if args.yes:
        return True
    if not sys.stdin.isatty():
        return None
    return input(f"{question} Start? [y/N] ").strip().lower() in ("y", "yes")


def cmd_validate(args: argparse.Namespace, client: Any) -> int:
    """`cranegw commission --validate FILE --to X`: the daemon, restarted with FILE, makes one move to X and
    reports its Table-I indices; this command compares them with `cranegw simulate`'s prediction for FILE (the
    same move, shifted to start at 0 m, the travel limits with it)."""
    from cranegw.analysis.simulation import simulate
    from cranegw.config import with_overrides
    from cranegw.gateway.commission import identified_values

    if args.to is None:
        print("cranegw: --validate needs the move's target: --to X (m)", file=sys.stderr)
        return ExitCode.USAGE
    cfg = load_config(args.validate)
    plan = client.request("commission", {"validate": args.to, "dry_run": True})
    if not plan["ok"]:
        print(f"cranegw: refused: {plan.get('error')}", file=sys.stderr)
        return ExitCode.REFUSED
    expected, running = identified_values(cfg), plan["config"]
    differ = [f"{key}: the daemon {running[key]:.6g}, the file {value:.6g}" for key, value in expected.items()
              if not math.isclose(value, running[key], rel_tol=1e-9, abs_tol=1e-12)]
    if differ:
        print(f"cranegw: refused: the daemon does not run {args.validate} ({'; '.join(differ)}): restart it with "
              f"`cranegw run --config {args.validate}`", file=sys.stderr)
        return ExitCode.REFUSED
    print(plan["message"])
    confirmed = _confirm(args, f"The crane will move from {plan['start_m']:.3f} m to {args.to:g} m.")
    if confirmed is None:
        print("cranegw: the validation move moves the crane: confirm with --yes (no terminal to ask on)",
              file=sys.stderr)
        return ExitCode.USAGE
    if not confirmed:
        print("cranegw: not started")
        return ExitCode.OK
    result = _run(client, {"validate": args.to}, _follow_validation, "the validation move failed")
    if isinstance(result, ExitCode):
        return result
    start = result["start_m"]
    shifted = with_overrides(cfg, limits={"travel_min_m": cfg.limits.travel_min_m - start,
                                          "travel_max_m": cfg.limits.travel_max_m - start})
    predicted = simulate(shifted, args.to - start, result["duration_s"]).metrics.as_dict()
    measured = result["metrics"]
    goals = index_goals(measured, predicted, "measured", "predicted")
    out = {"config": args.validate, "start_m": start, "target_m": args.to, "measured": measured,
           "predicted": predicted, "goals": goals}
    Path(args.out).mkdir(parents=True, exist_ok=True)
    path = Path(args.out) / "validation.json"
    path.write_text(json.dumps(out, indent=2) + "\n")
    print(f"validation move {start:.4f} m → {args.to:g} m with {args.validate}:")
    for name, metrics in (("measured", measured), ("predicted", predicted)):
        print(f"  {name:9s}: ts {_cell(metrics.get('ts_s'))} s, θmax {_cell(metrics.get('theta_max_deg'))}°, "
              f"residual {_cell(metrics.get('residual_swing_deg'))}°, final error "
              f"{_cell(metrics.get('final_error_m'))} m")
    met = all(goal.get("within_5_percent", goal.get("below_0_5_deg")) for goal in goals.values())
    for index, goal in goals.items():
        verdict = goal.get("within_5_percent", goal.get("below_0_5_deg"))
        print(f"  {index}: {'goal met' if verdict else 'goal MISSED'}")
    print(f"  validation: {path}")
    return ExitCode.OK if met else ExitCode.FAILED


def _run(client: Any, target: dict[str, Any], follow: Callable[[Any], dict[str, Any]], failed: str
         ) -> dict[str, Any] | ExitCode:
    """Ask the daemon to `commission` `target` and `follow` it to its end: its result when done, else the exit
    code (refused, interrupted by Ctrl-C — which stops the crane —, or `failed`)."""
    reply = client.request("commission", target)
    if not reply["ok"]:
        print(f"cranegw: refused: {reply.get('error')}", file=sys.stderr)
        return ExitCode.REFUSED
    print(reply["message"])
    try:
        result = follow(client)
    except KeyboardInterrupt:
        client.request("stop")
        print("cranegw: commission: interrupted (Ctrl-C): stopped", file=sys.stderr)
        return ExitCode.INTERRUPTED
    if result["state"] != "done":
        print(f"cranegw: {failed}: {result.get('error')}", file=sys.stderr)
        return ExitCode.FAILED
    return result


def _follow_validation(client: Any) -> dict[str, Any]:
    while True:
        result = client.request("status").get("validation") or {}
        if result.get("ended"):
            return result
        time.sleep(POLL_S)


def _follow(client: Any) -> dict[str, Any]:
    step = None
    while True:
        status = client.request("status")
        result = status.get("commission") or {}
        if result.get("step") != step:
            step = result.get("step")
            print(f"  step {step} ({100 * result.get('progress', 0.0):.0f} %)")
        if result.get("ended"):
            return result
        time.sleep(POLL_S)


# the goals of issue 27 on what is identified: (relative or absolute, bound)
GOALS = {"crane.rope_length_m": ("relative", 0.01), "crane.payload_mass_kg": ("relative", 0.05),
         "crane.friction_coulomb_n": ("relative", 0.10), "crane.swing_sensor_zero_deg": ("absolute", 0.02),
         "total_mass_kg": ("relative", 0.03), "crane.hook_offset_m": ("absolute", 0.005)}
VALIDATION_TOLERANCE = 0.05        # settling time and θmax within 5 % of the same move with the true config
RESIDUAL_SWING_GOAL_DEG = 0.5


def true_values(plant: Config) -> dict[str, float]:
    """What commissioning should find on the simulated crane `plant` (its sim.* overrides applied); with a double
    pendulum the effective length is that of its primary mode, g/ω1², and the payload the hook and the load."""
    from cranegw.core.physics import double_pendulum_frequencies

    crane = plant.sim.plant(plant.crane)
    length, payload = crane.rope_length_m, crane.payload_mass_kg
    if crane.rigging_length_m > 0.0:
        omega = double_pendulum_frequencies(crane.rope_length_m, crane.rigging_length_m, crane.hook_mass_kg,
                                            crane.payload_mass_kg, crane.gravity_m_s2)[0]
        length, payload = crane.gravity_m_s2 / omega ** 2, crane.payload_mass_kg + crane.hook_mass_kg
    return {"crane.swing_sensor_zero_deg": plant.sim.sensors.angle_offset_deg,
            "crane.rope_length_m": length, "crane.trolley_mass_kg": crane.trolley_mass_kg,
            "crane.payload_mass_kg": payload, "crane.friction_coulomb_n": crane.friction_coulomb_n,
            "crane.friction_kr_n_s2_m2": crane.friction_kr_n_s2_m2, "total_mass_kg": crane.trolley_mass_kg + payload,
            "crane.hook_offset_m": crane.hook_offset_m}


def errors_against(result: dict[str, Any], truth: dict[str, float]) -> dict[str, dict[str, Any]]:
    """Each identified value beside the plant's, its error and, where the issue sets one, its goal met or not."""
    found = {**{key: entry["value"] for key, entry in result["identified"].items()},
             "total_mass_kg": result["total_mass_kg"]["value"]}
    out = {}
    for key, value in found.items():
        true = truth[key]
        row: dict[str, Any] = {"identified": value, "true": true, "error": value - true,
                               "relative_error": (value - true) / true if true else None}
        if key in GOALS:
            kind, bound = GOALS[key]
            error = abs(row["relative_error"] if kind == "relative" else row["error"])
            row["goal"] = {kind: bound, "met": error <= bound}
        out[key] = row
    return out


def frequencies(result: dict[str, Any], plant: Config) -> dict[str, Any]:
    """The swing's frequencies found beside the plant's (a double pendulum's two modes, hanging from a fixed
    point; a single pendulum's one)."""
    from cranegw.core.physics import double_pendulum_frequencies

    crane = plant.sim.plant(plant.crane)
    if crane.rigging_length_m > 0.0:
        true = double_pendulum_frequencies(crane.rope_length_m, crane.rigging_length_m, crane.hook_mass_kg,
                                           crane.payload_mass_kg, crane.gravity_m_s2)
    else:
        true = (math.sqrt(crane.gravity_m_s2 / (crane.rope_length_m + crane.hook_offset_m)), None)
    swing = result["swing"]
    return {"primary_rad_s": swing["omega_n_rad_s"], "second_rad_s": swing["second_omega_rad_s"],
            "damping_ratio": swing["damping_ratio"], "true_primary_rad_s": true[0], "true_second_rad_s": true[1]}


def _crane_overrides(values: dict[str, float]) -> dict[str, float]:
    return {key.split(".")[1]: value for key, value in values.items() if key.startswith("crane.")}


def validation_goals(validation: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The move with the identified config against the same move with the true config."""
    return index_goals(validation["commissioned"], validation["true_config"], "commissioned", "true_config")


def index_goals(ours: dict[str, Any], reference: dict[str, Any], name: str, reference_name: str) -> dict[str, Any]:
    """Issue 27's goals for a validation move: its settling time and θmax within 5 % of `reference`'s (the same
    move with the true config, or as simulated), its residual swing below 0.5°."""
    out: dict[str, Any] = {}
    for index in ("ts_s", "theta_max_deg"):
        a, b = ours.get(index), reference.get(index)
        close = a is not None and b is not None and abs(a - b) <= VALIDATION_TOLERANCE * abs(b)
        out[index] = {name: a, reference_name: b, "within_5_percent": close}
    residual = ours.get("residual_swing_deg")
    out["residual_swing_deg"] = {"value": residual, "below_0_5_deg": residual is not None
                                 and residual < RESIDUAL_SWING_GOAL_DEG}
    return out


def commission_demo(cfg: Config, args: argparse.Namespace) -> int:
    """`cranegw demo --commission`: commission the simulated crane, then the validation moves."""
    import asyncio

    from cranegw.analysis.simulation import simulate
    from cranegw.cli.demo import run_commission_demo, run_demo
    from cranegw.config import with_overrides

    if args.target or args.hoist or args.realtime or args.manual or args.cycle:
        raise ValueError("demo --commission runs in lockstep on its own moves: no --target, --hoist, --realtime, "
                         "--manual, --cycle")
    plant = load_config(args.plant) if args.plant else None
    result = asyncio.run(run_commission_demo(cfg, plant, tuple(args.range), args.speed_cap, log_dir=args.log_dir))
    if result["state"] != "done":
        print(f"cranegw: commissioning failed in step {result['step']}: {result['error']}", file=sys.stderr)
        return ExitCode.FAILED
    truth = true_values(plant if plant is not None else cfg)
    found = {key: entry["value"] for key, entry in result["identified"].items()}
    identified = with_overrides(cfg, crane=_crane_overrides(found))
    true_cfg = with_overrides(cfg, crane=_crane_overrides({key: truth[key] for key in found}))
    target = 0.6
    validation = {name: asyncio.run(run_demo(c, target, 15.0, plant=plant)).metrics.as_dict()
                  for name, c in (("commissioned", identified), ("true_config", true_cfg), ("defaults", cfg))}
    validation["predicted"] = simulate(identified, (target,), 15.0).metrics.as_dict()
    paths = write_results(Path(args.log_dir) / "commission", args.config, result, validation)
    errors = errors_against(result, truth)
    out = {"protocol": cfg.protocol, "plant": args.plant, "crane_time_s": result["crane_time_s"],
           "identified": errors, "frequencies": frequencies(result, plant if plant is not None else cfg),
           "scale": result.get("scale"),
           "validation": {"target_m": target, **validation},
           "validation_goals": validation_goals(validation), "files": paths}
    if args.json:
        print(json.dumps(out))
        return ExitCode.OK
    print(f"demo --commission: {cfg.protocol}, plant {args.plant or 'the config itself'}, "
          f"{result['crane_time_s']:.1f} s of crane time")
    for key, row in errors.items():
        goal = row.get("goal")
        verdict = "" if goal is None else ("  goal met" if goal["met"] else "  goal MISSED")
        print(f"  {key:30s} {row['identified']:10.5g}  true {row['true']:10.5g}  error {row['error']:+.3g}{verdict}")
    for name, metrics in validation.items():
        print(f"  move to {target:g} m, {name:12s}: ts {_cell(metrics.get('ts_s'))} s, θmax "
              f"{_cell(metrics.get('theta_max_deg'))}°, residual {_cell(metrics.get('residual_swing_deg'))}°")
    for what, path in paths.items():
        print(f"  {what}: {path}")
    return ExitCode.OK
