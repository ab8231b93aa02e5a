"""The picture of the scene (docs/scene.png): the `/scene` messages of a log drawn with matplotlib, primitive for
primitive as they say (boxes, balls, line strips, labels with their colours and sizes), not a screenshot of a
viewer (why: docs/LOGS.md, "The crane in the 3D panel").

    python -m devtools.scene_picture docs/scene.png              # a cycle demo: config/cycle-bridge-hoist.yaml
    python -m devtools.scene_picture OUT.png --log DIR [--at S]  # the scene of a log S seconds after its first

`scene_at` plays the messages as a viewer does: each message's deletions first, then its entities, each
replacing the entity of its id. The load's trail is the load's position in every message up to then.
"""

from __future__ import annotations

import argparse
import asyncio
import itertools
import tempfile
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from cranegw.config import axis_names, load_config
from cranegw.config.cycle import load_cycle
from cranegw.log.reader import read_messages
from cranegw.log.scene import MATCHING_ID, SCENE_TOPIC

ROOT = Path(__file__).resolve().parents[1]
DEMO_CONFIG = ROOT / "config/bridge-hoist.yaml"
DEMO_CYCLE = ROOT / "config/cycle-bridge-hoist.yaml"
DEMO_AT_S = 25.6                  # the leg from the fixture to the shelf, over the rack


def scene_at(messages: Iterable[tuple[int, dict[str, Any]]], until_ns: int) -> tuple[dict[str, dict], list]:
    """The entities shown after the messages (log time ns, message) up to `until_ns`, by id, and the load's
    trail (its points, in order)."""
    shown: dict[str, dict] = {}
    trail = []
    for log_ns, message in messages:
        if log_ns > until_ns:
            break
        for deletion in message["deletions"]:
            if deletion["type"] == MATCHING_ID:
                shown.pop(deletion["id"], None)
            else:
                shown.clear()
        for entity in message["entities"]:
            shown[entity["id"]] = entity
        if "load" in shown:
            position = shown["load"]["cubes"][0]["pose"]["position"]
            trail.append((position["x"], position["y"], position["z"]))
    return shown, trail


def _rgba(color: dict[str, float]) -> tuple[float, float, float, float]:
    return color["r"], color["g"], color["b"], color["a"]


def _box_faces(cube: dict[str, Any]) -> list[list[tuple[float, float, float]]]:
    p, s = cube["pose"]["position"], cube["size"]
    lo = (p["x"] - s["x"] / 2, p["y"] - s["y"] / 2, p["z"] - s["z"] / 2)
    hi = (p["x"] + s["x"] / 2, p["y"] + s["y"] / 2, p["z"] + s["z"] / 2)
    corner = [[(lo, hi)[i][axis] for axis, i in enumerate(bits)] for bits in itertools.product((0, 1), repeat=3)]
    # the six faces by their corners' indices: 4·x + 2·y + z, each bit 0 at `lo` and 1 at `hi`
    faces = ((0, 1, 3, 2), (4, 5, 7, 6), (0, 1, 5, 4), (2, 3, 7, 6), (0, 2, 6, 4), (1, 3, 7, 5))
    return [[tuple(corner[i]) for i in face] for face in faces]


def render(entities: dict[str, dict], trail: list, out: Path, title: str) -> None:
    """Draw the entities (and the trail) into `out` (PNG)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    fig = plt.figure(figsize=(9, 6.5), dpi=110)
    ax = fig.add_subplot(projection="3d")
    points = []
    for entity in entities.values():
        for cube in entity["cubes"]:
            faces = _box_faces(cube)
            points += [corner for face in faces for corner in face]
            color = _rgba(cube["color"])
            ax.add_collection3d(Poly3DCollection(faces, facecolors=[color], edgecolors=[(*color[:3], 0.6)],
                                                 linewidths=0.4))
        for sphere in entity["spheres"]:
            p = sphere["pose"]["position"]
            ax.scatter([p["x"]], [p["y"]], [p["z"]], s=60, color=[_rgba(sphere["color"])], depthshade=False)
        for line in entity["lines"]:
            xyz = [(q["x"], q["y"], q["z"]) for q in line["points"]]
            points += xyz
            ax.plot(*zip(*xyz, strict=True), color=_rgba(line["color"]), linewidth=max(1.0, 300 * line["thickness"]))
        for text in entity["texts"]:
            p = text["pose"]["position"]
            ax.text(p["x"], p["y"], p["z"], text["text"], color=_rgba(text["color"]), fontsize=8)
    if len(trail) > 1:
        ax.plot(*zip(*trail, strict=True), color=(0.15, 0.45, 0.85, 0.5), linewidth=1, linestyle=":")
    lo = [min(p[i] for p in points) for i in range(3)]
    hi = [max(p[i] for p in points) for i in range(3)]
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(0.0, hi[2])
    ax.set_box_aspect([hi[0] - lo[0], hi[1] - lo[1], hi[2]])
    ax.set_xlabel("x (trolley), m")
    ax.set_ylabel("y (bridge), m")
    ax.set_zlabel("z, m")
    ax.locator_params(axis="y", nbins=3)
    ax.view_init(elev=20, azim=-64)
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)


def picture(log: Path, out: Path, at_s: float) -> dict[str, dict]:
    """The scene of `log` `at_s` after its first scene message, drawn into `out`; the entities drawn."""
    messages = [(log_ns, message) for _, log_ns, message in read_messages(log, topics=[SCENE_TOPIC])]
    if not messages:
        raise ValueError(f"{log}: no {SCENE_TOPIC} messages (daemon.scene_interval_s 0?)")
    entities, trail = scene_at(messages, messages[0][0] + round(at_s * 1e9))
    render(entities, trail, out, f"{SCENE_TOPIC} at {at_s:g} s: {len(entities)} entities as the messages draw them "
           "(matplotlib, not a viewer)")
    return entities


def demo_log(directory: Path) -> Path:
    """The sample cycle of the lab crane with a bridge and a hoist over its two zones (`cranegw demo --cycle`),
    logged into `directory`."""
    from cranegw.cli.demo import run_cycle_demo

    cfg = load_config(DEMO_CONFIG)
    cycle = load_cycle(DEMO_CYCLE, axis_names(cfg), cfg.hoist.drive != "none")
    asyncio.run(run_cycle_demo(cfg, cycle, log_dir=str(directory)))
    return directory


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("--log", type=Path, help="a log (file or directory; default: a demo log made now)")
    parser.add_argument("--at", type=float, default=DEMO_AT_S, help="seconds after the first scene message")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as scratch:
        log = args.log if args.log is not None else demo_log(Path(scratch))
        entities = picture(log, args.out, args.at)
    print(f"{args.out}: {', '.join(sorted(entities))}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
