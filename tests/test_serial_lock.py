"""hil.testing.serial_lock: under pytest-xdist a real-time test never overlaps another test."""
import json

import pytest

pytest_plugins = ["pytester"]

HEAD = """
import json, os, time
import pytest

def _log(name, t0, t1):
    with open(os.environ["SPANS"], "a") as f:
        f.write(json.dumps([name, t0, t1]) + "\\n")
"""
PLAIN = """
@pytest.mark.parametrize("i", range(6))
def test_plain(i):
    t0 = time.monotonic(); time.sleep(0.15); _log(f"plain{i}", t0, time.monotonic())
"""
REALTIME = """
@pytest.mark.realtime
@pytest.mark.parametrize("i", range(2))
def test_rt(i):
    t0 = time.monotonic(); time.sleep(0.3); _log(f"rt{i}", t0, time.monotonic())
"""


@pytest.mark.parametrize("one_module", [True, False])
def test_a_realtime_test_runs_alone_on_two_workers(pytester, monkeypatch, one_module):
    """Plain and real-time tests on two workers (in one module, or in two): no real-time test's
    span overlaps another test's; the plain ones do run side by side (the lock is shared)."""
    spans = pytester.path / "spans.jsonl"
    monkeypatch.setenv("SPANS", str(spans))
    if one_module:
        pytester.makepyfile(test_mix=HEAD + PLAIN + REALTIME)
    else:
        pytester.makepyfile(test_plain=HEAD + PLAIN, test_rt=HEAD + REALTIME)
    res = pytester.runpytest_subprocess("-n", "2", "--dist", "load", "-p", "no:cacheprovider")
    res.assert_outcomes(passed=8)
    got = [json.loads(line) for line in spans.read_text().splitlines()]
    rts = [s for s in got if s[0].startswith("rt")]
    assert len(rts) == 2 and len(got) == 8
    for name, a, b in rts:
        for other, c, d in got:
            if other != name:
                assert d <= a or c >= b, f"{other} ran {c:.3f}-{d:.3f}, beside {name} ({a:.3f}-{b:.3f})"
    plain = sorted((c, d) for n, c, d in got if n.startswith("plain"))
    assert any(plain[i + 1][0] < plain[i][1] for i in range(len(plain) - 1)), "plain tests never overlapped"


def test_without_xdist_nothing_is_locked(pytester, monkeypatch):
    monkeypatch.setenv("SPANS", str(pytester.path / "spans.jsonl"))
    pytester.makepyfile(test_mix=HEAD + PLAIN + REALTIME)
    pytester.runpytest_subprocess("-p", "no:cacheprovider").assert_outcomes(passed=8)
    assert not list(pytester.path.glob("dct-hil-tests-*"))
