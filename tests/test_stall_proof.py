"""The stall proof behind the real-time tests' retry-then-skip (`devtools.harness`): only a stall within the
failed attempt and longer than its deadline excuses a retry, and the retry names it."""

from __future__ import annotations

import os
import signal
import time

import pytest

from devtools import harness
from devtools.harness import Stall, StallProbe, proving_stall, retry_on_proven_stall

DEADLINE_S = 1 / 64              # 15.6 ms, exact in binary: the test of "as long as" is exact


def test_only_a_stall_longer_than_the_deadline_within_the_attempt_proves():
    started, ended = 100.0, 130.0
    stalls = [Stall(0, 99.0, 99.9),            # before the attempt, however long
              Stall(1, 130.1, 131.0),          # after it
              Stall(0, 110.0, 110.015625),     # within, as long as the deadline: cannot have failed it
              Stall(1, 120.0, 120.0078125)]    # within, shorter
    assert proving_stall(stalls, started, ended, DEADLINE_S) is None
    assert proving_stall(stalls, started, ended, DEADLINE_S / 2) == Stall(0, 110.0, 110.015625)


def test_the_longest_proving_stall_counts_also_one_that_overlaps_an_end_of_the_attempt():
    stalls = [Stall(0, 99.98, 100.02), Stall(1, 129.95, 130.05), Stall(0, 115.0, 115.03)]
    assert proving_stall(stalls, 100.0, 130.0, DEADLINE_S) == Stall(1, 129.95, 130.05)
    assert proving_stall(stalls[:1], 100.0, 130.0, DEADLINE_S) == Stall(0, 99.98, 100.02)
    assert proving_stall(stalls, 100.0, 130.0, 0.2) is None


def test_a_stall_describes_its_time_in_the_attempt_and_its_length():
    text = Stall(1, 112.5, 112.64).describe(attempt_started_s=100.0)
    assert text.startswith("140 ms on CPU 1, 12.500 s into the attempt") and "112.500–112.640" in text


class _Probe:
    """A `StallProbe` whose stalls are given: `lengths[i]` (s) in the i-th attempt, half a second before
    the attempt asked."""

    def __init__(self, lengths: list[float]):
        self.lengths = lengths

    def __call__(self) -> _Probe:
        return self

    def __enter__(self) -> _Probe:
        return self

    def __exit__(self, *exc: object) -> None:
        pass

    def stalls(self) -> list[Stall]:
        start = time.monotonic() - 0.5
        return [Stall(0, start, start + self.lengths.pop(0))]


def _attempts(results: list):
    def attempt():
        time.sleep(0.6)                 # the stall lies within the attempt
        return results.pop(0)
    return attempt


def test_a_failed_attempt_is_retried_after_a_stall_longer_than_its_deadline_which_it_names(monkeypatch, capsys):
    monkeypatch.setattr(harness, "StallProbe", _Probe([0.040]))
    assert retry_on_proven_stall(_attempts([None, "moved"]), "the move", DEADLINE_S) == "moved"
    out = capsys.readouterr().out
    assert "the move: retrying after a stall longer than the deadline 16 ms: attempt 1: 40 ms on CPU 0" in out


def test_a_failed_attempt_without_a_stall_longer_than_its_deadline_fails_the_test(monkeypatch):
    monkeypatch.setattr(harness, "StallProbe", _Probe([0.014]))
    with pytest.raises(pytest.fail.Exception, match=r"did not stall for longer than the attempt's deadline 16 ms "
                                                    r".*14 ms on CPU 0"):
        retry_on_proven_stall(_attempts([None, "moved"]), "the move", DEADLINE_S)


def test_proven_stalls_in_every_attempt_skip_naming_each(monkeypatch):
    monkeypatch.setattr(harness, "StallProbe", _Probe([0.020, 0.150, 0.030]))
    with pytest.raises(pytest.skip.Exception) as skipped:
        retry_on_proven_stall(_attempts([None, None, None]), "the move", DEADLINE_S)
    message = str(skipped.value)
    assert all(f"attempt {n}: {ms} ms on CPU 0" in message for n, ms in ((1, 20), (2, 150), (3, 30)))


def test_the_probe_reports_a_stall_of_its_process_with_its_start_and_end():
    with StallProbe() as probe:
        proc = probe._procs[0]
        time.sleep(0.05)
        stopped = time.monotonic()
        os.kill(proc.pid, signal.SIGSTOP)
        time.sleep(0.2)
        os.kill(proc.pid, signal.SIGCONT)
        resumed = time.monotonic()
        stall = proving_stall([s for s in probe.stalls() if s.cpu == min(os.sched_getaffinity(0))],
                              stopped, resumed, 0.15)
    assert stall is not None and stall.start_s <= stopped + 0.005 and stall.end_s >= resumed - 0.005
