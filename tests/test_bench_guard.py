"""The benchmarks' own bookkeeping (issue 25): the budget guard's verdicts and `python -m bench`'s rule for
keeping a deterministic section."""

from __future__ import annotations

import bench.__main__ as bench_main
from bench import verdict


def test_a_goal_missed_by_more_than_20_percent_is_missed_and_within_it_is_said_so():
    assert verdict(50.0, 50.0) == "met"
    assert verdict(55.0, 50.0) == "missed by 10 % (within the 20 % margin)"
    assert verdict(60.0, 50.0).endswith("(within the 20 % margin)")
    assert verdict(60.5, 50.0) == "MISSED by 21 %"
    # a speed: at least the goal
    assert verdict(31.0, 30.0, higher_is_better=True) == "met"
    assert verdict(25.0, 30.0, higher_is_better=True) == "missed by 20 % (within the 20 % margin)"
    assert verdict(24.0, 30.0, higher_is_better=True) == "MISSED by 25 %"


def test_a_section_is_found_by_its_topic_whatever_issues_its_title_names():
    text = ("# Benchmarks\n\n## Lockstep demo speed (issue 3)\n\nTook 9 s.\n\nfigures\n\n"
            "## Two axes: every planner (issues 14, 22)\n\nTook 60 s.\n")
    assert bench_main.section_of(text, "Lockstep demo speed (issues 3, 25)") == \
        "## Lockstep demo speed (issue 3)\n\nTook 9 s.\n\nfigures\n"
    assert bench_main.section_of(text, "Two axes: every planner").startswith("## Two axes")
    assert bench_main.section_of(text, "Hoisting") is None


def test_the_inputs_key_of_the_deterministic_grids_follows_every_source_and_config(tmp_path, monkeypatch):
    for name in ("cranegw/core/a.py", "sim_drive/b.py", "config/c.yaml", "bench/d.py", "devtools/e.py"):
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text("x = 1\n")
    monkeypatch.setattr(bench_main, "ROOT", tmp_path)
    first = bench_main.inputs_key()
    assert bench_main.inputs_key() == first
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs/BENCHMARKS.md").write_text("the document it writes is no input\n")
    assert bench_main.inputs_key() == first
    for name in ("cranegw/core/a.py", "config/c.yaml"):
        before = bench_main.inputs_key()
        (tmp_path / name).write_text("x = 2\n")
        assert bench_main.inputs_key() != before
