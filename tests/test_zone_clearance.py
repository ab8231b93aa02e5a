"""The randomised clearance test of issue 26: 100 seeded random cycles with random zones and targets on the lab
crane with a hoist (config/hoist.yaml). Every leg is planned or refused by the path planner (through the
gateway's `move`, `Gateway.start_leg`); a refusal names a zone or a limit; every planned leg runs on the
simulated crane (the gateway and the simulated drive frame by frame, lockstep: devtools/cycles.py), and the
simulated load, swinging on its rope, never comes closer to any zone than that zone's margin."""

from __future__ import annotations

from pathlib import Path

import pytest

from cranegw.config import load_config
from devtools.cycles import random_cycles

ROOT = Path(__file__).resolve().parents[1]
SEED = 26
CYCLES = 100


@pytest.mark.slow
def test_100_random_cycles_plan_or_refuse_and_the_simulated_load_never_enters_a_margin():
    out = random_cycles(load_config(ROOT / "config" / "hoist.yaml"), range(CYCLES), SEED)
    # not vacuous: most legs planned and run, some refused by a zone
    assert out.cycles == CYCLES and out.planned >= CYCLES and out.refused >= 5, (out.planned, out.refused)
    assert out.unnamed == []
    assert out.violations == [], f"{len(out.violations)} ticks within a margin, the first: {out.violations[:3]}"
    assert out.smallest_spare_m >= 0.0
