"""The console script's start-up: python-can's eager asammdf import is skipped when the command
cannot need MDF, and kept when it can (hil._entry). Each check runs a fresh interpreter, since the
guard only acts before python-can is imported."""
from __future__ import annotations

import importlib.util
import json
import subprocess
import sys

import pytest

from hil._entry import needs_mdf

HAS_ASAMMDF = importlib.util.find_spec("asammdf") is not None

PROBE = """
import json, sys
from hil._entry import skip_unused_mdf_import
hidden = skip_unused_mdf_import(sys.argv[1:])
import can
loaded = sys.modules.get("asammdf") is not None
print(json.dumps({"hidden": hidden, "asammdf_loaded": loaded, "pandas_loaded": "pandas" in sys.modules}))
"""


def probe(*argv: str) -> dict:
    out = subprocess.run([sys.executable, "-c", PROBE, *argv], capture_output=True, text=True,
                         timeout=120, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


@pytest.mark.parametrize("argv, expected", [
    (["run", "case1"], False),
    (["replay", "runs/case1/can.log"], False),
    (["decode", "drive.MF4"], True),
    (["record", "--log", "out.mf4"], True),
    (["mdf", "runs/case1"], True),
    (["run", "case1", "--out", "runs/mdf_check"], True),     # conservative: any mention keeps it
])
def test_needs_mdf_reads_the_command_line(argv, expected):
    assert needs_mdf(argv) is expected


@pytest.mark.skipif(not HAS_ASAMMDF, reason="asammdf is not installed here: python-can never imports it")
def test_a_command_without_mdf_starts_without_asammdf_and_pandas():
    r = probe("run", "case1")
    assert r == {"hidden": True, "asammdf_loaded": False, "pandas_loaded": False}


@pytest.mark.skipif(not HAS_ASAMMDF, reason="asammdf is not installed here: nothing to keep")
def test_an_mdf_command_keeps_python_can_s_mf4_support():
    r = probe("mdf", "runs/case1", "-o", "case1.mf4")
    assert r["hidden"] is False and r["asammdf_loaded"] is True


def test_the_cli_without_asammdf_refuses_an_mf4_log_clearly(tmp_path):
    """What the hidden import leaves: python-can's own MF4 error, had a command reached it."""
    code = ("import sys; sys.modules['asammdf'] = None\n"
            "import can\n"
            "try:\n    can.LogReader(sys.argv[1])\nexcept NotImplementedError as e:\n    print('refused:', e)\n")
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path / "x.mf4")], capture_output=True,
                         text=True, timeout=120, check=True).stdout
    assert "refused:" in out and "asammdf" in out
