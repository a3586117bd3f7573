"""The test framework: drives in code and their assertions (:mod:`.drives`: ``Rig``, ``LiveDrive``;
:mod:`.drive_result`: ``Drive``; :mod:`.limits`), the shift, launch and production metrics
(:mod:`.metrics` with its jerk filter :mod:`.lowpass`, :mod:`.production_metrics`), a drive's
``summary.json`` (:mod:`.summary`), replay of a recorded drive into a TCM (:mod:`.replay_tcm`, with
:mod:`.replay_log`, :mod:`.replay_external` in real time, :mod:`.replay_virtual` in virtual time,
:mod:`.replay_compare`, :mod:`.replay_report`) and
the pytest plugin (:mod:`.plugin`, entry point ``dct_hil``). The published suite that uses it is
:mod:`hil.suite`.

It may import :mod:`hil.logs` and :mod:`hil.rig`; never the tools or the command line. The UDS
diagnostic tester (a udsoncan client bound to the rig's bus, and its pytest fixture) goes here.

    from hil.testing import Rig, ScenarioBuilder, ShiftLimits
"""
from hil.testing.drives import (Drive, HilAssertion, LaunchLimits, LiveDrive, PreselectionLimits, Rig,  # noqa: F401
                                ScenarioBuilder, ShiftLimits, Signals, describe_launch, describe_preselection,
                                describe_shift)
from hil.testing.drives import __all__  # noqa: F401
