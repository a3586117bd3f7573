"""Engine torque intervention on and off, side by side: Case 1 and Case 2.

    python bench/intervention.py

Runs each case twice in lockstep (tcm.intervention.enabled true / false) and prints, per shift,
duration, peak jerk and clutch friction energy for both, with the ratio. Deterministic: the
numbers do not depend on the machine's load.
"""
from __future__ import annotations

import os
import sys

from hil.testing.metrics import summarize
from hil.rig.runner import run_lockstep
from hil.rig.scenario import load_scenario
from tcm.calibration import load_calibration


def shifts(case: str, enabled: bool):
    r = run_lockstep(load_scenario(case), cal=load_calibration({"intervention.enabled": enabled}))
    return summarize(r.trace)["shifts"]


def main() -> int:
    print(f"$ python {' '.join(sys.argv)}   (load average {os.getloadavg()[0]:.2f})")
    for case in ("case1", "case2"):
        on, off = shifts(case, True), shifts(case, False)
        print(f"\n{case}: intervention on | off")
        print(f"{'shift':6} {'kind':20} {'dur_s on':>8} {'off':>6} {'jerk on':>8} {'off':>6} "
              f"{'E_kJ on':>8} {'off':>6} {'E on/off':>8}")
        used = set()
        for a in on:
            b = next((x for i, x in enumerate(off) if i not in used and (x["from_gear"], x["to_gear"]) ==
                      (a["from_gear"], a["to_gear"])), None)
            if b is None or a["duration_s"] is None or b["duration_s"] is None:
                continue
            used.add(off.index(b))
            ratio = a["friction_energy_j"] / b["friction_energy_j"] if b["friction_energy_j"] else float("nan")
            print(f"{a['from_gear']}-{a['to_gear']:<4} {a['kind']:20} {a['duration_s']:8.2f} {b['duration_s']:6.2f} "
                  f"{a['max_abs_jerk_m_s3']:8.1f} {b['max_abs_jerk_m_s3']:6.1f} "
                  f"{a['friction_energy_j'] / 1e3:8.2f} {b['friction_energy_j'] / 1e3:6.2f} {ratio:8.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
