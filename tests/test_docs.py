"""The README's generated reference sections match their sources; config/paper.yaml is the paper."""

import dataclasses
from pathlib import Path

from cranegw.config import Config, load_config
from devtools.reference_docs import main as reference_docs

ROOT = Path(__file__).resolve().parents[1]


def test_readme_reference_sections_are_current():
    assert reference_docs(["--check", str(ROOT / "README.md")]) == 0


def test_paper_yaml_states_the_built_in_defaults_but_the_papers_own_velocity_and_feedforward():
    """The built-in defaults are the paper's crane and gains; config/paper.yaml adds the paper's exact law
    (friction feed-forward on the measured velocity, from a filtered difference; the swing angle as
    measured) for Table I."""
    paper = load_config(ROOT / "config" / "paper.yaml")
    default = Config()
    assert paper.crane == default.crane
    assert paper.planner == dataclasses.replace(default.planner, swing_angle_filter_s=0.0)
    assert paper.controller == dataclasses.replace(default.controller, friction_compensation="measured",
                                                   velocity_estimator="difference")
    assert paper.planner.swing_gain == 8.0 and paper.crane.rope_length_m == 0.75
