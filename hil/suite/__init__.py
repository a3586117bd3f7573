"""The published TCM test suite, built with the dct-hil pytest plugin.

Run it against our TCM (lockstep)::

    python -m pytest --pyargs hil.suite

or against yours, in real time on a bus that crosses processes::

    python -m pytest --pyargs hil.suite --tcm-command "./my_tcm" --hil-interface socketcan --hil-channel vcan0

Failing drives leave their trace, CAN log, plot and scenario under ``hil-artifacts/``.
"""
