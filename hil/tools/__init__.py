"""Engineers' tools built on the rig and the test framework: parameter sweeps on Dask
(:mod:`.sweep`, :mod:`.sweep_results`) and the live bus monitor (:mod:`.monitor`,
:mod:`.monitor_feed`, :mod:`.monitor_view`).

They may import :mod:`hil.testing`, :mod:`hil.logs` and :mod:`hil.rig`; never the command line.
Calibration by search (an optimiser proposing calibrations, Dask running the drives) and the
bad-shift search go here.
"""
