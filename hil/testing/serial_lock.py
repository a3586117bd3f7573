"""Under pytest-xdist, a real-time test never runs beside another test (pytest11 entry point
``dct_hil_serial``).

A test that needs the wall clock (a real-time drive, a recorder, a player) is judged by the CPU
the other workers leave it. Real-time tests are those marked ``realtime``, and every test of a run
whose rig drives in real time (``--tcm-command`` or ``--hil-realtime``). Each test holds a lock on
files shared by the workers of one run for as long as it runs (set-up, call, tear-down): a
real-time test an exclusive one, any other test a shared one, readers-writer with a gate so the
real-time test is not starved (it takes the gate exclusively, then the lock; another test passes
the gate shared, then takes the lock shared): while a real-time test waits no new test starts, and
it begins once the running ones end. In one process (no xdist, or ``-n 0``) nothing is locked.
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

import pytest

try:
    import fcntl
except ImportError:                 # not a POSIX system: nothing is locked
    fcntl = None

MARKER = "realtime"


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", f"{MARKER}: needs the wall clock; under pytest-xdist it never runs "
                                       "beside another test (hil.testing.serial_lock)")


def _realtime(item: pytest.Item) -> bool:
    if item.get_closest_marker(MARKER) is not None:
        return True
    opt = item.config.getoption
    try:
        return bool(opt("--tcm-command") or opt("--hil-realtime"))
    except ValueError:           # the dct_hil plugin is not loaded (-p no:dct_hil)
        return False


def _lock_dir(config: pytest.Config) -> Path | None:
    """The run's lock folder on an xdist worker (one per test run: the controller's run id)."""
    worker = getattr(config, "workerinput", None)
    if worker is None or fcntl is None:
        return None
    d = Path(tempfile.gettempdir()) / f"dct-hil-tests-{worker['testrunuid']}"
    d.mkdir(exist_ok=True)
    return d


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None):
    d = _lock_dir(item.config)
    if d is None:
        yield
        return
    exclusive = _realtime(item)
    gate = os.open(d / "gate", os.O_RDWR | os.O_CREAT, 0o600)
    lock = os.open(d / "lock", os.O_RDWR | os.O_CREAT, 0o600)
    try:
        if exclusive:
            fcntl.flock(gate, fcntl.LOCK_EX)
            fcntl.flock(lock, fcntl.LOCK_EX)
        else:
            fcntl.flock(gate, fcntl.LOCK_SH)
            fcntl.flock(lock, fcntl.LOCK_SH)
            fcntl.flock(gate, fcntl.LOCK_UN)
        yield
    finally:
        os.close(lock)                 # closing releases the locks
        os.close(gate)
