"""``dct-hil params``: the plant parameters, the TCM calibration and the derived figures."""
from __future__ import annotations

import argparse
import json

from plant.params import derived_figures, load_params
from tcm.calibration import load_calibration


def add_subparser(sub) -> argparse.ArgumentParser:
    pa = sub.add_parser("params", help="print the plant parameters, TCM calibration and derived figures")
    pa.add_argument("--json", action="store_true")
    pa.set_defaults(func=cmd_params)
    return pa


def cmd_params(args) -> int:
    ps = load_params()
    cal = load_calibration()
    derived = derived_figures(ps)
    doc = {"plant": {f"plant.{k}": v for k, v in ps.as_dict().items()},
           "tcm": {f"tcm.{k}": v for k, v in cal.as_dict().items()},
           "derived": derived,
           "reflected_inertia_kgm2": derived["reflected_inertia_kgm2"]}
    if args.json:
        print(json.dumps(doc, indent=2))
        return 0
    print("# plant parameters (override with --set plant.NAME=VALUE)")
    for k, v in doc["plant"].items():
        print(f"{k} = {v['value']} [{v['unit']}]  -- {v['source']}")
    print("\n# TCM calibration (override with --set tcm.NAME=VALUE)")
    for k, v in doc["tcm"].items():
        print(f"{k} = {v}")
    print("\n# derived figures")
    print(json.dumps(derived, indent=2))
    return 0
