"""Shared test helpers: the repository root, waiting on conditions (never bare sleeps), loopback
endpoints, unique rigs. Import them as ``from tests.conftest import REPO, wait_for, unique_rig``.

And the suite's order (pytest-xdist, ``-n 2 --dist loadgroup`` in pyproject.toml): the tests that
spawn real runs (tests/process, tests/multihost: sensitive to load) are one xdist group, so they
run one after another on one worker at normal scheduling, while the other tests run on the other
worker at SCHED_IDLE (as root: the kernel gives them only the CPU the real runs leave). The
SocketCAN programs (a qemu guest: a core for about two minutes) start once the serial tests that
judge a run's timing are done, beside the last serial ones (``BESIDE_THE_GUEST``, ``_SuiteOrder``)."""

from __future__ import annotations

import os
import shutil
import tempfile
import time
import uuid
from pathlib import Path
from typing import Any, Callable, TypeVar

import pytest

T = TypeVar("T")

REPO = Path(__file__).resolve().parents[1]
"""The repository root (scenario files, docs, subprocess working directory)."""


def wait_for(cond: Callable[[], T], timeout_s: float, what: str, period_s: float = 0.02) -> T:
    """Poll ``cond`` until it returns something truthy (returned) or fail after ``timeout_s``.

    The timeout only bounds the wait; nothing is asserted about how long it took."""
    deadline = time.monotonic() + timeout_s
    while True:
        v = cond()
        if v:
            return v
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(period_s)


def unique_rig(prefix: str = "t") -> str:
    """A rig name no other test (or concurrent run on this machine) uses."""
    return f"{prefix}{uuid.uuid4().hex[:10]}"


def loopback_endpoint() -> str:
    """``tcp/127.0.0.1:<port free a moment ago>``."""
    from harness.transport.zenoh_backend import free_tcp_endpoint

    return free_tcp_endpoint()


SERIAL = ("tests/process/", "tests/multihost/")
"""Node ids of the tests that spawn real runs: one after another, never beside each other."""
BESIDE_THE_GUEST = ("tests/process/test_cli_defects.py", "tests/process/test_transport.py",
                    "tests/process/test_sweep_interrupt.py",
                    "tests/process/test_links.py::test_a_realtime_sweep_runs_the_real_processes_and_writes_its_files")
"""Serial tests that judge no run's timing (configuration errors, node behaviour by event order, a
sweep's files, never their figures or verdicts): they run last of the serial ones, beside the
SocketCAN guest. Not the transport bench (``LAST_BEFORE_THE_GUEST``): its rows need loops that
work, and beside the guest's boot a 1.5 s 1 kHz row once applied no command in its window."""
LAST_BEFORE_THE_GUEST = ("tests/process/test_bench.py",)
"""Serial tests run after every other timing-judged one and before the guest starts: the transport
bench, where it ran before (late in the suite), only no longer beside the guest."""
WANTS_PROGRAMS = ("tests/socketcan/test_vcan.py", "tests/socketcan/test_vcan_nodes.py")
"""Node ids of the tests that read the SocketCAN programs' outcome (tests/socketcan/programs.py)."""
SHARED_ENV = "TARC_TESTS_SHARED"


def _is_worker(config: pytest.Config) -> bool:
    return hasattr(config, "workerinput")


class _SuiteOrder:
    """In the process that sees every test's report (xdist's controller, or the only pytest process):
    once every serial test but those ``BESIDE_THE_GUEST`` has finished, start the SocketCAN programs if a selected test reads them;
    print their summary lines; remove the shared directory at the end."""

    def __init__(self, config: pytest.Config, shared: Path) -> None:
        self.config = config
        self.shared = shared
        self.serial_left: set[str] | None = None
        self.wanted = False
        self.started = False
        self.failures = 0

    def _collected(self, ids: list[str]) -> None:
        if self.serial_left is not None or self.config.option.collectonly:  # every worker reports the same
            return
        self.serial_left = {i for i in ids if i.startswith(SERIAL) and not i.startswith(BESIDE_THE_GUEST)}
        self.wanted = any(i.startswith(WANTS_PROGRAMS) for i in ids)
        if self.wanted:
            from tests.socketcan.programs import WANTED_FILE

            (self.shared / WANTED_FILE).touch()
        self._maybe_start()

    def _maybe_start(self) -> None:
        if self.wanted and not self.started and self.serial_left is not None and not self.serial_left:
            from tests.socketcan.programs import STARTED_FILE, start_in_background

            self.started = True
            if not (self.shared / STARTED_FILE).exists():  # a fixture of this process may have run them itself
                start_in_background(self.shared)

    @pytest.hookimpl(optionalhook=True)
    def pytest_xdist_node_collection_finished(self, node: Any, ids: list[str]) -> None:
        self._collected(list(ids))

    def pytest_collection_finish(self, session: pytest.Session) -> None:  # no xdist: this process collects
        self._collected([item.nodeid for item in session.items])

    def pytest_runtest_logreport(self, report: pytest.TestReport) -> None:
        if report.failed:
            self.failures += 1
            maxfail = int(self.config.option.maxfail or 0)
            if maxfail and self.failures >= maxfail and self.wanted and not self.started:
                # -x / --maxfail: the serial tests will never all finish; a waiting fixture must not wait
                from tests.socketcan.programs import Outcome, write_outcome

                self.started = True
                write_outcome(self.shared, Outcome(skip=f"the session stops after {self.failures} failure(s) "
                                                        "(-x / --maxfail): the SocketCAN programs were not run"))
        # "???": xdist's report for a test whose worker crashed (its id carries the group as "@serial")
        if self.serial_left and report.when in ("teardown", "???"):
            self.serial_left.discard(report.nodeid.removesuffix("@serial"))
            self._maybe_start()

    def pytest_terminal_summary(self, terminalreporter: Any) -> None:
        from tests.socketcan.programs import LINES_FILE

        lines = self.shared / LINES_FILE
        if lines.exists():
            for line in dict.fromkeys(lines.read_text().splitlines()):  # once each, whichever worker wrote it
                terminalreporter.write_line(line)

    def pytest_sessionfinish(self) -> None:
        """A session that ends before the programs did (-x, Ctrl-C) leaves no guest running."""
        from tests.socketcan.vcan_guest import stop_running_guests

        stop_running_guests()

    def pytest_unconfigure(self) -> None:
        shutil.rmtree(self.shared, ignore_errors=True)


def pytest_configure(config: pytest.Config) -> None:
    if not _is_worker(config):
        shared = Path(tempfile.mkdtemp(prefix="tarc-tests-"))
        os.environ[SHARED_ENV] = str(shared)  # before xdist starts its workers: they inherit it
        config.pluginmanager.register(_SuiteOrder(config, shared), "tarc-suite-order")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    # stable: the bench after the other timing-judged serial tests, then the serial tests beside the guest, the
    # tests that wait for the guest last
    def rank(item: pytest.Item) -> int:
        node = item.nodeid
        return (3 if node.startswith(WANTS_PROGRAMS) else 2 if node.startswith(BESIDE_THE_GUEST)
                else 1 if node.startswith(LAST_BEFORE_THE_GUEST) else 0)

    items.sort(key=rank)
    for item in items:
        if item.nodeid.startswith(SERIAL):
            item.add_marker(pytest.mark.xdist_group("serial"))


def pytest_runtest_setup(item: pytest.Item) -> None:
    """On an xdist worker, as root: a serial test at normal scheduling, any other at SCHED_IDLE."""
    if _is_worker(item.config) and os.geteuid() == 0:
        policy = os.SCHED_OTHER if item.nodeid.startswith(SERIAL) else os.SCHED_IDLE
        if os.sched_getscheduler(0) != policy:
            from harness.transport.realtime import set_every_thread

            set_every_thread(policy)  # every thread: a Zenoh runtime started by an earlier test too


@pytest.fixture
def rig() -> str:
    return unique_rig()
