"""pytest plugin for TCM tests (registered as ``dct_hil`` through the ``pytest11`` entry point).

Fixtures:

* ``rig`` -- a :class:`hil.testing.drives.Rig`: the plant and a TCM. Ours in lockstep by default;
  ``--tcm-command CMD`` starts yours for each drive on ``--hil-interface``/``--hil-channel``, in
  virtual time (each 10 ms tick granted by HIL_SimClock, completed by its TCM_SimAck: repeatable,
  whatever the machine's load) or, with ``--hil-realtime``, paced by the wall clock;
  ``--hil-virtual-time`` / ``--hil-realtime`` without ``--tcm-command`` run ours as a process in
  that mode. The mode is said in the report's header.
* ``scenario`` -- a fresh :class:`hil.testing.drives.ScenarioBuilder` named after the test.
* ``shift_limits`` -- the :class:`hil.testing.drives.ShiftLimits` from ``--hil-limits`` (a TOML file) or
  the defaults of this plugin.
* ``launch_limits`` -- the :class:`hil.testing.drives.LaunchLimits` from the ``[launch]`` table of the
  same file, or the defaults of this plugin.
* ``preselection_limits`` -- the :class:`hil.testing.drives.PreselectionLimits` from the
  ``[preselection]`` table of the same file (none checked by default).

Our TCM only: a test marked ``@pytest.mark.ours_only("why")`` needs our TCM (a live drive, our
calibration, our TCM's own status conventions beyond the DBC); with ``--tcm-command`` it is
skipped, the reason naming why, instead of failing on a TCM it does not apply to. ``--hil-set
tcm.*`` (our TCM's calibration) together with ``--tcm-command`` is a usage error: an external TCM
has its own calibration.

Artifacts: when a test that drove the rig fails (or always, with ``--hil-artifacts-always``), each
of its drives writes ``trace.csv``, ``can.log``, ``summary.json``, ``scenario.toml`` and
``plot.png`` into ``<dir>/<test id>/<drive>/``; ``<dir>`` is ``--hil-artifacts`` or, with
``--junitxml``, ``hil-artifacts`` next to the XML, else ``hil-artifacts`` in the rootdir. The
directory is recorded as the ``hil_artifacts`` property of the test case in the JUnit XML and
named in the failure report.

Real time: when a failing test's real-time drive lost real time (a node held off the CPU past the
receive timeouts, ``realtime.descheduled`` of its summary), the report gets a ``dct-hil real
time`` section saying so: such a failure may be the machine's, not the TCM's. When the TCM's
own frames stopped for more than 2.5 cycles while the rig ran on time (``realtime.tcm_silences``),
a ``dct-hil TCM silent`` section says when and for how long.
"""
from __future__ import annotations

import re
import tomllib
from pathlib import Path

import pytest

ARTIFACTS_KEY = pytest.StashKey[dict]()


def pytest_addoption(parser):
    g = parser.getgroup("dct-hil", "DCT HIL rig (dct-hil)")
    g.addoption("--tcm-command", default=None, metavar="CMD",
                help="test this TCM (started per drive, on --hil-interface) instead of ours")
    g.addoption("--hil-interface", default=None, help="python-can interface for real-time drives "
                "(udp_multicast inside a private network namespace, socketcan)")
    g.addoption("--hil-channel", default=None, help="channel for real-time drives (vcan0, a multicast group)")
    g.addoption("--hil-bitrate", type=int, default=None)
    g.addoption("--hil-realtime", action="store_true",
                help="real time: the TCM of --tcm-command (or ours, as a process) paced by the wall clock")
    g.addoption("--hil-virtual-time", action="store_true",
                help="virtual time (the default with --tcm-command): the TCM process runs tick by tick off "
                     "HIL_SimClock; without --tcm-command, ours as a process")
    g.addoption("--hil-allow-network", action="store_true", help="let udp_multicast route off this machine")
    g.addoption("--hil-artifacts", default=None, metavar="DIR", help="where failing drives write their trace, log and plot")
    g.addoption("--hil-artifacts-always", action="store_true", help="write the artifacts of passing tests too")
    g.addoption("--hil-limits", default=None, metavar="TOML", help="shift-quality limits for the shift_limits fixture")
    g.addoption("--hil-set", action="append", default=[], metavar="KEY=VALUE",
                help="plant.* / tcm.* overrides for every drive (as dct-hil run --set)")


def pytest_configure(config):
    config.addinivalue_line("markers", "hil: a test that drives the DCT HIL rig")
    config.addinivalue_line("markers", "ours_only(reason): needs our TCM; skipped, with the reason, when "
                            "--tcm-command names an external TCM")
    tcm_sets = [kv for kv in (config.getoption("--hil-set") or []) if kv.startswith("tcm.")]
    if tcm_sets and config.getoption("--tcm-command"):
        raise pytest.UsageError(f"--hil-set {tcm_sets[0]}: tcm.* overrides are our TCM's calibration; the "
                                "external TCM of --tcm-command has its own (give it its settings in its command)")
    if config.getoption("--hil-realtime") and config.getoption("--hil-virtual-time"):
        raise pytest.UsageError("--hil-realtime and --hil-virtual-time exclude each other")


def _rig_of(config, **kw):
    from hil.testing.drives import Rig
    return Rig(tcm_command=config.getoption("--tcm-command"), interface=config.getoption("--hil-interface"),
               channel=config.getoption("--hil-channel"), bitrate=config.getoption("--hil-bitrate"),
               realtime=config.getoption("--hil-realtime"), virtual_time=config.getoption("--hil-virtual-time"),
               allow_network=config.getoption("--hil-allow-network"), **kw)


def pytest_report_header(config):
    return f"dct-hil rig: {_rig_of(config).mode}"


def ours_only_skip(item, tcm_command: str | None) -> str | None:
    """The skip reason of ``item`` when it is marked ``ours_only`` and ``tcm_command`` names an
    external TCM, else None."""
    mark = item.get_closest_marker("ours_only")
    if mark is None or not tcm_command:
        return None
    why = mark.args[0] if mark.args else mark.kwargs.get("reason", "")
    return f"needs our TCM, not the external {tcm_command!r}" + (f": {why}" if why else "")


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item):
    reason = ours_only_skip(item, item.config.getoption("--tcm-command"))
    if reason:
        pytest.skip(reason)


@pytest.hookimpl(hookwrapper=True, tryfirst=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    rep = outcome.get_result()
    item.stash.setdefault(ARTIFACTS_KEY, {})[rep.when] = rep


def _artifact_root(config) -> Path:
    opt = config.getoption("--hil-artifacts")
    if opt:
        return Path(opt)
    xml = getattr(config.option, "xmlpath", None)
    if xml:
        return Path(xml).resolve().parent / "hil-artifacts"
    return Path(config.rootpath) / "hil-artifacts"


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("_")[:120] or "test"


@pytest.fixture
def rig(request, record_property):
    """The plant and a TCM (see the module docstring); artifacts of its drives on failure."""
    from hil.rig.options import split_overrides
    cfg = request.config
    plant_over, tcm_over = split_overrides(cfg.getoption("--hil-set") or [])
    cmd = cfg.getoption("--tcm-command")
    r = _rig_of(cfg, params=plant_over, calibration={} if cmd else tcm_over)
    yield r
    reports = request.node.stash.get(ARTIFACTS_KEY, {})
    failed = any(rep.failed for rep in reports.values())
    if not r.drives or not (failed or cfg.getoption("--hil-artifacts-always")):
        return
    out = _artifact_root(cfg) / _safe(request.node.nodeid)
    names: dict[str, int] = {}
    for d in r.drives:
        n = names[d.scenario.name] = names.get(d.scenario.name, 0) + 1
        d.write_artifacts(out / (_safe(d.scenario.name) + (f"_{n}" if n > 1 else "")))
    record_property("hil_artifacts", str(out))
    rep = reports.get("call")
    if rep is not None and rep.failed:
        rep.sections.append(("dct-hil artifacts", f"trace, CAN log, plot and scenario of {len(r.drives)} drive(s): {out}"))
        lost = realtime_lost(r.drives)
        if lost:
            rep.sections.append(("dct-hil real time", lost))
        quiet = tcm_went_quiet(r.drives)
        if quiet:
            rep.sections.append(("dct-hil TCM silent", quiet))


def realtime_lost(drives) -> str | None:
    """What to tell the user when a real-time drive's rig lost real time (a node off the CPU long
    enough that receivers may have timed out: ``realtime.descheduled`` of the summary), else None."""
    eps = []
    for d in drives:
        rt = d.summary.get("realtime") or {}
        eps += [(d.scenario.name, e) for e in (rt.get("descheduled") or {}).get("episodes", [])]
    if not eps:
        return None
    name, worst = max(eps, key=lambda x: x[1]["desched_ms"])
    return (f"{RT_LOST} {len(eps)} time(s) (worst: {worst['node']} off the CPU {worst['desched_ms']} ms at "
            f"t={worst['t_s']:.2f} s of {name}): frames missed their slots and receivers may have timed out, "
            "so this failure may be the machine's, not the TCM's. Rerun on a quieter machine (see the "
            "drive's summary.json, realtime.descheduled).")


def tcm_went_quiet(drives) -> str | None:
    """What to tell the user when the TCM's frames stopped during a real-time drive while the rig
    ran on time (``realtime.tcm_silences`` episodes of cause ``tcm``), else None."""
    from hil.rig.realtime import format_silences
    for d in drives:
        text = format_silences(d.summary.get("realtime") or {})
        if text:
            return f"{d.scenario.name}: {text} (see the drive's summary.json, realtime.tcm_silences)"
    return None


#: how :func:`realtime_lost` starts (what a wrapper looks for in pytest's output)
RT_LOST = "the rig lost real time"


@pytest.fixture
def scenario(request):
    """A fresh scenario builder named after the test (10 s, lever in D)."""
    from hil.testing.drives import ScenarioBuilder
    return ScenarioBuilder(_safe(request.node.name))


#: the shift_limits fixture's defaults: power-on upshifts of the thesis take 0.4-0.8 s (section 5.1);
#: the jerk and energy limits are those our TCM keeps with margin on the published suite's drives
DEFAULT_LIMITS = {"max_duration_s": 0.8, "max_jerk_m_s3": 60.0, "max_friction_energy_j": 20000.0,
                  "no_negative_offgoing_torque": False}


#: the launch_limits fixture's defaults: 20 m/s^3 at the lock leaves our TCM's launches (lockstep,
#: and real time with a tick of loop delay) a margin and still fails a slammed clutch (a final
#: approach still closing at thousands of rpm/s). 700 rpm and 2 km/h are the published suite's
#: stall warning and hill-start roll-back bounds. Duration and energy depend on pedal and grade: a
#: test sets them for its drive.
DEFAULT_LAUNCH_LIMITS = {"max_lock_jerk_m_s3": 20.0, "min_engine_rpm": 700.0, "max_rollback_kmh": 2.0}


def _limits_file(request) -> tuple[str | None, dict]:
    path = request.config.getoption("--hil-limits")
    if not path:
        return None, {}
    try:
        return path, tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise pytest.UsageError(f"--hil-limits {path}: {e}") from None


@pytest.fixture
def shift_limits(request):
    """ShiftLimits from --hil-limits (keys of hil.testing.drives.ShiftLimits at the top level of the
    file) or DEFAULT_LIMITS."""
    from hil.testing.drives import ShiftLimits
    path, doc = _limits_file(request)
    data = dict(DEFAULT_LIMITS)
    data.update({k: v for k, v in doc.items() if k not in ("launch", "preselection")})
    try:
        if "kinds" in data:
            data["kinds"] = tuple(data["kinds"])
        return ShiftLimits(**data)
    except TypeError as e:
        raise pytest.UsageError(f"--hil-limits {path}: {e}") from None


def _limits_table(request, name: str, cls, defaults: dict):
    """``cls`` from the ``[name]`` table of --hil-limits over ``defaults``; a usage error names
    the file and the table."""
    path, doc = _limits_file(request)
    table = doc.get(name, {})
    if not isinstance(table, dict):
        raise pytest.UsageError(f"--hil-limits {path}: '{name}' must be a table ([{name}]), not {table!r}")
    try:
        return cls(**{**defaults, **table})
    except TypeError as e:
        raise pytest.UsageError(f"--hil-limits {path}: [{name}]: {e}") from None


@pytest.fixture
def launch_limits(request):
    """LaunchLimits from the ``[launch]`` table of --hil-limits (keys of hil.testing.drives.LaunchLimits)
    or DEFAULT_LAUNCH_LIMITS."""
    from hil.testing.drives import LaunchLimits
    return _limits_table(request, "launch", LaunchLimits, DEFAULT_LAUNCH_LIMITS)


@pytest.fixture
def preselection_limits(request):
    """PreselectionLimits from the ``[preselection]`` table of --hil-limits (keys of
    hil.testing.drives.PreselectionLimits); without one, nothing is checked."""
    from hil.testing.drives import PreselectionLimits
    return _limits_table(request, "preselection", PreselectionLimits, {})
