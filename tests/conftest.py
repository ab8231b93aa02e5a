"""Shared pytest setup for cranegw's tests."""

import logging
import os

import pytest
from vcan import vcan_unavailable_reason


def pytest_runtest_setup(item: pytest.Item) -> None:
    # A vcan test needs kernel SocketCAN, which this host kernel lacks: skip it with the reason.
    # scripts/vcan-vm sets CRANEGW_REQUIRE_VCAN=1, so a broken VM fails the run instead of skipping.
    if item.get_closest_marker("vcan") is not None:
        reason = vcan_unavailable_reason()
        if reason is not None:
            if os.environ.get("CRANEGW_REQUIRE_VCAN") == "1":
                pytest.fail(f"CRANEGW_REQUIRE_VCAN=1 but {reason}", pytrace=False)
            pytest.skip(reason)


@pytest.fixture(autouse=True)
def _root_logger_restored():
    # `cranegw run` in-process (cli_main) points the root logger at that test's captured stderr, which pytest
    # closes after it: a later test's log lines would then fail with "--- Logging error ---" on its stderr.
    root = logging.getLogger()
    handlers, level = root.handlers[:], root.level
    yield
    root.handlers[:] = handlers
    root.setLevel(level)
