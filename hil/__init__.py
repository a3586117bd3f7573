"""The rig: everything around the plant and the TCM, by subsystem. Layers, top to bottom (each
may import only those below it; import-linter's contract in pyproject.toml enforces it):

- :mod:`hil.cli`: the ``dct-hil`` command line, one thin module per subcommand.
- :mod:`hil.suite`: the published pytest suite (``pytest --pyargs hil.suite``).
- :mod:`hil.tools`: engineers' tools built on the rig: parameter sweeps, the live bus monitor.
- :mod:`hil.testing`: the test framework: the pytest plugin, drives and limits, metrics, run
  summaries, replay-tcm.
- :mod:`hil.logs`: CAN logs: read and write every format, record, replay, decode, MDF, plot.
- :mod:`hil.rig`: the rig itself: buses, clocks, lockstep and real-time runners, scenarios, faults.

``hil`` imports ``dbc``, ``plant`` and ``tcm``; nothing in those imports ``hil``.
"""
