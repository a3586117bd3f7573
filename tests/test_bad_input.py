"""Bad input for the log tools: hil.logs.io.read_frames, hil.logs.decode and ``dct-hil decode``.

Every broken file is made here, in tmp_path, with python-can's own writers (BLFWriter,
ASCWriter, CanutilsLogWriter) and then damaged.  What must hold:

* a file that yields nothing usable (missing, a directory, an unknown suffix, empty, a binary
  file named .log, garbage from the start) is :class:`hil.logs.io.LogError` in the API and, in
  ``dct-hil decode``, exactly one line ``dct-hil: error: FILE: ...`` on stderr and exit code 2;
* a damaged file keeps every good frame before and after the damage, and names the line (text)
  or frame (binary) where it is; decode exits 0 with the report on stderr;
* no traceback, ever; python-can's own log warnings do not leak to stderr either;
* a DBC mismatch (no frame of the log in the DBC) says so in one line with the ids seen and
  how many frames each; a DBC id with the wrong DLC is counted per message, with the DLC seen;
* fuzzed with hypothesis: random bytes and mutated valid .log/.asc/.blf files never make the
  readers raise anything but LogError, nor hang, and what they return is sane.

tests/test_logs.py has the corrupt-candump fixture, a corrupt ASC, a truncated BLF and the
basic unreadable cases on the reference run; this file covers the rest, on small synthetic logs.
"""
from __future__ import annotations

import gzip
import os
import pathlib
import random
import signal
import tempfile
from contextlib import contextmanager

import can
import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from dbc import Encoder
from hil.cli import main
from hil.logs.decode import decode_frames, decode_log, report_lines
from hil.logs.io import Frames, LogError, read_frames

N = 120     # frames of the clean logs


def clean_messages(n: int = N) -> list[can.Message]:
    """n frames of three DBC messages, 10 ms apart, valid CRCs and counters."""
    enc = Encoder()
    signals = (("ECM_EngineData", "EngineSpeed", 800.0), ("ABS_VehicleData", "VehicleSpeed", 0.0),
               ("GSM_Lever", "LeverPosition", 3))
    out = []
    for i in range(n):
        name, sig, v0 = signals[i % 3]
        m = enc.encode(name, {sig: v0 + i * (sig != "LeverPosition")}, 0.0)
        out.append(can.Message(timestamp=1.0 + 0.01 * i, arbitration_id=m.arbitration_id,
                               is_extended_id=False, data=m.data, channel=0))
    return out


def write_log(path: pathlib.Path, msgs, **kw) -> pathlib.Path:
    writer = {".blf": can.BLFWriter, ".asc": can.ASCWriter, ".log": can.CanutilsLogWriter}[path.suffix]
    if path.suffix == ".log":
        kw.setdefault("channel", "vcan0")
    with writer(str(path), **kw) as w:
        for m in msgs:
            w.on_message_received(m)
    return path


def decode_cli(capsys, path, *more) -> tuple[int, str, str]:
    rc = main(["decode", str(path), "-o", os.devnull, *more])
    out, err = capsys.readouterr()
    assert "Traceback" not in err and "Traceback" not in out
    return rc, out, err


def assert_one_line_usage_error(capsys, path, *needles) -> str:
    rc, out, err = decode_cli(capsys, path)
    assert rc == 2, err
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"dct-hil: error: {path}: "), lines[0]
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


def same_frames(got: Frames, want: list[can.Message]) -> None:
    assert len(got) == len(want)
    assert got.can_id.tolist() == [m.arbitration_id for m in want]
    assert [bytes(got.data[i, :got.length[i]]) for i in range(len(got))] == [bytes(m.data) for m in want]
    if len(want):   # times from the first frame: ASC and BLF store them from their own start
        assert np.allclose(got.t - got.t[0], [m.timestamp - want[0].timestamp for m in want], atol=2e-6)


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    d = tmp_path_factory.mktemp("clean")
    msgs = clean_messages()
    return {
        "msgs": msgs,
        ".log": write_log(d / "clean.log", msgs),
        ".asc": write_log(d / "clean.asc", msgs),
        ".blf": write_log(d / "clean.blf", msgs),
        "blf_raw": write_log(d / "raw.blf", msgs, compression_level=0),   # containers uncompressed
    }


# --------------------------------------------------------------------------
# files that are not logs at all: one line, exit 2
# --------------------------------------------------------------------------

def _make_unusable(kind: str, d: pathlib.Path, clean) -> tuple[pathlib.Path, tuple[str, ...]]:
    rnd = random.Random(kind)
    junk = bytes(rnd.getrandbits(8) for _ in range(4000))
    if kind == "missing":
        return d / "nothing.log", ("no such file",)
    if kind == "directory":
        p = d / "logs.blf"
        p.mkdir()
        return p, ("is a directory",)
    if kind == "directory without suffix":
        p = d / "runs"
        p.mkdir()
        return p, ("is a directory",)
    if kind == "unknown suffix":
        p = d / "x.candump"
        p.write_text("(1.0) vcan0 100#00\n")
        return p, ("unknown log format", "'.candump'", ".blf")
    if kind == "no suffix":
        p = d / "capture"
        p.write_text("(1.0) vcan0 100#00\n")
        return p, ("unknown log format", "no suffix")
    if kind == "empty .blf":
        p = d / "empty.blf"
        p.write_bytes(b"")
        return p, ("empty file (0 bytes)",)
    if kind == "empty .log":
        p = d / "empty.log"
        p.write_bytes(b"")
        return p, ("empty file (0 bytes)", "no frames")
    if kind == "empty .asc":
        p = d / "empty.asc"
        p.write_bytes(b"")
        return p, ("empty file (0 bytes)", "no frames")
    if kind == ".asc without frames":
        return write_log(d / "header_only.asc", []), ("no CAN frames",)
    if kind == ".blf without frames":
        return write_log(d / "header_only.blf", []), ("no CAN frames",)
    if kind == "binary named .log":
        p = d / "firmware.log"
        p.write_bytes(junk)
        return p, ("not a readable candump -L log", "binary data")
    if kind == "binary named .asc":
        p = d / "firmware.asc"
        p.write_bytes(junk)
        return p, ("not a readable ASC log", "binary data")
    if kind == "junk .blf":
        p = d / "junk.blf"
        p.write_bytes(junk)
        return p, ("not a readable BLF log",)
    if kind == "text named .blf":
        p = d / "text.blf"
        p.write_bytes(clean[".log"].read_bytes())
        return p, ("not a readable BLF log",)
    if kind == "garbage text .log":
        p = d / "notes.log"
        p.write_text("2024-05-01 12:00:01 INFO rig started\n2024-05-01 12:00:02 INFO bus up\n")
        return p, ("not a readable candump -L log", "2 unreadable lines", "line 1")
    if kind == "an .asc named .log":
        p = d / "vector.log"
        p.write_bytes(clean[".asc"].read_bytes())
        return p, ("not a readable candump -L log", "line 1")
    if kind == "not gzip":
        p = d / "plain.log.gz"
        p.write_bytes(clean[".log"].read_bytes())
        return p, ("not a readable candump -L log", "gzip")
    raise AssertionError(kind)


UNUSABLE = ("missing", "directory", "directory without suffix", "unknown suffix", "no suffix",
            "empty .blf", "empty .log", "empty .asc", ".asc without frames", ".blf without frames",
            "binary named .log", "binary named .asc", "junk .blf", "text named .blf",
            "garbage text .log", "an .asc named .log", "not gzip")


@pytest.mark.parametrize("kind", UNUSABLE)
def test_unusable_input_is_one_line_and_exit_2(kind, tmp_path, clean, capsys):
    path, needles = _make_unusable(kind, tmp_path, clean)
    line = assert_one_line_usage_error(capsys, path, *needles)
    assert len(line) < 400, line
    # the API: LogError naming the file, except for logs that are empty but well-formed
    # (a candump of a silent bus): those read as no frames, it is decode that refuses them
    if kind in ("empty .log", "empty .asc", ".asc without frames", ".blf without frames"):
        fr = read_frames(path)
        assert len(fr) == 0 and not fr.problems
        assert len(decode_log(path)["t_s"]) == 0
    else:
        with pytest.raises(LogError, match="^" + str(path).replace(".", r"\.")):
            read_frames(path)


# --------------------------------------------------------------------------
# damaged files: the good frames kept, the damage named
# --------------------------------------------------------------------------

def test_truncated_blf_keeps_the_frames_before_and_warns(clean, tmp_path, capsys):
    raw = clean["blf_raw"].read_bytes()
    cut = tmp_path / "cut.blf"
    cut.write_bytes(raw[: len(raw) * 3 // 5])
    fr = read_frames(cut)
    assert 0 < len(fr) < N
    same_frames(fr, clean["msgs"][: len(fr)])
    assert fr.problem_counts == {"read_error": 1}, fr.problems
    assert fr.problems[0].where == f"frame {len(fr) + 1}"
    rc, _, err = decode_cli(capsys, cut)
    assert rc == 0
    assert f"decode: {cut}: {len(fr)} frames read, 1 unreadable part" in err
    assert f"{cut}: 1 read error (first: frame {len(fr) + 1}: " in err and "truncated" in err


def test_blf_cut_anywhere_yields_a_prefix_or_a_clear_error(clean, tmp_path):
    """Every cut of the (uncompressed and compressed) BLF: a prefix of the frames and a
    problem naming the frame, or LogError when not even the header is left."""
    for key in ("blf_raw", ".blf"):
        raw = clean[key].read_bytes()
        for k, cut_at in enumerate(sorted({0, 1, 143, 144, 200} | set(range(0, len(raw), 97)))):
            p = tmp_path / f"cut_{key.strip('.')}_{k}.blf"
            p.write_bytes(raw[:cut_at])
            try:
                fr = read_frames(p)
            except LogError as e:
                assert str(e).startswith(f"{p}: ")
                continue
            same_frames(fr, clean["msgs"][: len(fr)])       # all of them if cut in the padding
            assert fr.problem_counts["read_error"] >= 1


def test_truncated_gz_keeps_the_frames_before(clean, tmp_path, capsys):
    for suffix in (".log", ".asc"):
        data = gzip.compress(clean[suffix].read_bytes())
        p = tmp_path / f"cut{suffix}.gz"
        p.write_bytes(data[: len(data) * 2 // 3])
        fr = read_frames(p)
        assert 0 < len(fr) < N
        same_frames(fr, clean["msgs"][: len(fr)])
        assert fr.problem_counts["read_error"] == 1
        assert "the rest of the file is unreadable" in fr.problems[-1].reason
        rc, _, err = decode_cli(capsys, p)
        assert rc == 0 and f"{p}: 1 read error (first: line " in err


def test_candump_garbage_lines_are_named_and_the_rest_is_kept(clean, tmp_path, capsys):
    lines = clean[".log"].read_text().splitlines()
    bad = {
        5: "\x00" * 40,                                          # a block zeroed by a crash
        10: "garbage",
        11: "(1.5) vcan0 ١٢٠#0000000000000000 R",                # non-ASCII digits as an id
        20: lines[20][:-5],                                      # truncated: odd hex digits
        30: "(1.0) vcan0 100#00112233445566ZZ R",
        40: "(inf) vcan0 100#0011223344556677 R",
        50: "\ufffd\ufffd binary \x07\x1b[2J",
    }
    out = list(lines)
    for i in sorted(bad, reverse=True):                         # each bad line instead of a good one
        out[i] = bad[i]
    p = tmp_path / "garbage.log"
    p.write_text("\n".join(out) + "\n(2.0) vcan0 1", encoding="utf-8")   # cut-off last line
    fr = read_frames(p)
    keep = [m for i, m in enumerate(clean["msgs"]) if i not in bad]
    same_frames(fr, keep)
    assert fr.problem_counts == {"bad_line": len(bad) + 1}
    assert sorted(int(pr.where.split()[1]) for pr in fr.problems) == sorted([i + 1 for i in bad] + [N + 1])
    rc, _, err = decode_cli(capsys, p)
    assert rc == 0
    assert f"{p}: 8 bad lines skipped (first: line 6: " in err
    assert "\x1b" not in err                                     # the excerpt is escaped


def test_corrupt_asc_lines_and_python_can_warnings(clean, tmp_path, capsys):
    lines = clean[".asc"].read_text().splitlines(keepends=True)
    first = next(i for i, line in enumerate(lines) if " Rx " in line)
    out = list(lines)
    # a CAN FD line whose DLC (9: 12 bytes) and data length (8) disagree: python-can logs a
    # warning and keeps the frame; it is a bad line here
    out[first + 3] = (" 0.030000 CANFD   1 Rx       100                                   0 0 9 8 "
                      "00 01 02 03 04 05 06 07        0    0     1000        0        0        0        0        0\n")
    out[first + 7] = "\x00\x00\x00\x00\n"
    out[first + 9] = out[first + 9][:11] + "\n"                  # cut after the channel: " 0.090000 1"
    p = tmp_path / "bad.asc"
    p.write_text("".join(out))
    fr = read_frames(p)
    keep = [m for i, m in enumerate(clean["msgs"]) if i not in (3, 7, 9)]
    same_frames(fr, keep)
    assert sorted(int(pr.where.split()[1]) for pr in fr.problems) == [first + 4, first + 8, first + 10]
    dlc = next(pr for pr in fr.problems if pr.where == f"line {first + 4}")
    assert "python-can" in dlc.reason and "DLC" in dlc.reason
    rc, _, err = decode_cli(capsys, p)
    assert rc == 0 and f"{p}: 3 bad lines skipped" in err
    # python-can's warning is in our report, not printed on its own
    assert all(line.startswith("decode: ") for line in err.splitlines()), err


def test_dbc_mismatch_names_the_ids_and_counts(tmp_path, capsys):
    rnd = random.Random(7)
    foreign = {0x3E8: 40, 0x18FEF100: 25, 0x7DF: 5}               # nothing of our bus
    msgs = []
    for fid, n in foreign.items():
        for _ in range(n):
            msgs.append(can.Message(timestamp=rnd.random(), arbitration_id=fid, is_extended_id=fid > 0x7FF,
                                    data=bytes(rnd.getrandbits(8) for _ in range(8))))
    msgs.sort(key=lambda m: m.timestamp)
    p = write_log(tmp_path / "other_car.log", msgs)
    res = decode_frames(read_frames(p))
    assert res.n_valid == 0 and res.rejected["unknown_id"] == 70
    line = [x for x in report_lines(res) if "none of" in x]
    assert line == [f"decode: none of the 70 frames in {p} match the DBC (ids seen, frames each: "
                    "0x3E8: 40, 0x18FEF100: 25, 0x7DF: 5; 70 with an id not in the DBC) -- "
                    "is this a log of this bus, or give the right --dbc"]
    rc, _, err = decode_cli(capsys, p)
    assert rc == 2 and line[0] in err                     # nothing to tabulate: unusable input
    assert "70 frames skipped: unknown id (0x3E8: 40, 0x18FEF100: 25, 0x7DF: 5; first at line 1)" in err


def test_dbc_ids_with_the_wrong_dlc_are_counted_per_message(clean, tmp_path, capsys):
    msgs = list(clean["msgs"])
    short = []
    for i, (fid, n) in enumerate([(0x100, 4)] * 6 + [(0x120, 7)] * 3 + [(0x120, 2)] + [(0x140, 0)] * 2):
        short.append(can.Message(timestamp=3.0 + i * 0.01, arbitration_id=fid, is_extended_id=False,
                                 data=bytes(n), dlc=n))
    p = write_log(tmp_path / "dlc.log", msgs + short)
    res = decode_frames(read_frames(p))
    assert res.rejected["wrong_dlc"] == 12 and res.n_valid == N
    assert res.rejected_by["wrong_dlc"] == {"ECM_EngineData": 6, "ABS_VehicleData": 4, "GSM_Lever": 2}
    assert res.wrong_lengths == {"ECM_EngineData": {4: 6}, "ABS_VehicleData": {7: 3, 2: 1},
                                 "GSM_Lever": {0: 2}}
    rc, _, err = decode_cli(capsys, p)
    assert rc == 0
    assert (f"{p}: 12 frames skipped: wrong DLC (ECM_EngineData: 6 with DLC 4 instead of 8, "
            f"ABS_VehicleData: 4 with DLC 2 (1), 7 (3) instead of 8, GSM_Lever: 2 with DLC 0 instead of 8; "
            f"first at line {N + 1})") in err
    # only wrong DLCs of DBC ids: nothing matches either, and the line says why
    only = write_log(tmp_path / "only_dlc.log", short)
    rc, _, err = decode_cli(capsys, only)
    assert rc == 2 and f"none of the 12 frames in {only} match the DBC" in err
    assert "0x100 ECM_EngineData: 6" in err and "12 with a wrong DLC" in err


# --------------------------------------------------------------------------
# fuzz: the readers never raise anything but LogError, never hang
# --------------------------------------------------------------------------

class Hang(Exception):
    pass


@contextmanager
def watchdog(seconds: float):
    """Raise Hang in the reader if it takes longer than ``seconds`` (a hang, not slowness)."""
    def fire(signum, frame):
        raise Hang(f"read_frames took more than {seconds} s")
    old = signal.signal(signal.SIGALRM, fire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


FUZZ = settings(max_examples=200, deadline=None, database=None, derandomize=True,
                suppress_health_check=list(HealthCheck))
_DIR = tempfile.TemporaryDirectory(prefix="dct-hil-fuzz-logs-")


def check_read(data: bytes, suffix: str) -> Frames | None:
    """Read ``data`` as a file with ``suffix``: Frames that make sense, or None on LogError."""
    p = pathlib.Path(_DIR.name) / f"fuzz{suffix}"
    p.write_bytes(data)
    try:
        with watchdog(20.0):
            fr = read_frames(p)
    except LogError as e:
        msg = str(e)
        assert msg.startswith(f"{p}: ") and "\n" not in msg, msg
        return None
    n = len(fr)
    assert fr.t.shape == fr.can_id.shape == fr.flags.shape == fr.length.shape == fr.where.shape == (n,)
    assert fr.data.shape[0] == n and fr.data.shape[1] >= 8
    assert np.isfinite(fr.t).all()
    assert (fr.length <= 64).all() and (fr.can_id <= 0x1FFFFFFF).all()
    assert (np.diff(fr.where) >= 0).all() if fr.where_unit == "line" else (np.diff(fr.where) > 0).all()
    assert fr.n_problems == sum(fr.problem_counts.values()) >= len(fr.problems)
    for pr in fr.problems:
        assert pr.path == str(p) and pr.kind in ("bad_line", "bad_frame", "read_error")
    res = decode_frames(fr)                     # whatever was read decodes without raising
    assert res.n_valid + res.n_rejected == n
    assert report_lines(res)[0].startswith(f"decode: {p}: {n} frames read")
    return fr


def mutate(raw: bytes, edits) -> bytes:
    b = bytearray(raw)
    for op, where, blob in edits:
        i = int(where * len(b))
        if op == "flip" and b:
            i = min(i, len(b) - 1)
            b[i] ^= blob[0] if blob and blob[0] else 0xFF
        elif op == "insert":
            b[i:i] = blob
        elif op == "delete":
            del b[i:i + 1 + len(blob) * 8]
        elif op == "overwrite":
            b[i:i + len(blob)] = blob
        elif op == "truncate":
            del b[i:]
        elif op == "duplicate":
            b[i:i] = b[i:i + 1 + len(blob) * 16]
    return bytes(b)


_edits = st.lists(st.tuples(st.sampled_from(("flip", "insert", "delete", "overwrite", "truncate", "duplicate")),
                            st.floats(0.0, 1.0), st.binary(max_size=24)), min_size=1, max_size=8)


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf"])
def test_fuzz_random_bytes_only_log_error(suffix):
    @FUZZ
    @given(data=st.one_of(st.binary(max_size=4096),
                          st.text(max_size=2000).map(lambda s: s.encode("utf-8", "surrogatepass"))))
    @example(data=b"")
    @example(data=b"\n" * 5000)
    @example(data=b"LOGG" + bytes(140))             # a BLF signature and nothing in it
    def run(data):
        check_read(data, suffix)

    run()


@pytest.mark.parametrize("source", [".log", ".asc", ".blf", "blf_raw"])
def test_fuzz_mutated_valid_logs_only_log_error(source, clean):
    path = clean[source]
    raw = path.read_bytes()
    suffix = path.suffix
    reads = []

    @FUZZ
    @given(edits=_edits)
    def run(edits):
        fr = check_read(mutate(raw, edits), suffix)
        reads.append(fr is not None and len(fr) > 0)

    run()
    # the mutations leave most files readable in part: the fuzz reaches the frame parsers
    assert sum(reads) > len(reads) // 10, (sum(reads), len(reads))


def test_fuzz_gz_damage_only_log_error(clean):
    raw = gzip.compress(clean[".log"].read_bytes())

    @settings(FUZZ, max_examples=100)
    @given(edits=_edits)
    def run(edits):
        check_read(mutate(raw, edits), ".log.gz")

    run()


def test_run_lockstep_takes_a_name_or_a_path_and_says_what_else_it_wants(tmp_path):
    """``run_lockstep("creep")`` died inside the session with AttributeError ('str' object has no
    attribute 'ambient_c'). A built-in's name and a scenario file's path now load as the CLI loads
    them; anything else is a TypeError naming what it takes; an unknown name the scenario error."""
    from hil.rig.runner import run_lockstep
    from hil.rig.scenario import ScenarioError, load_scenario
    by_name = run_lockstep("creep")
    assert by_name.scenario.name == "creep"
    path = tmp_path / "short.toml"
    path.write_text('name = "short"\nduration_s = 1.0\nlever = [[0.0, "D"]]\n')
    assert run_lockstep(path).trace["t_s"][-1] == pytest.approx(1.0)
    assert run_lockstep(load_scenario("creep")).trace["v_kmh"][-1] == pytest.approx(by_name.trace["v_kmh"][-1])
    with pytest.raises(TypeError, match="a Scenario, a built-in's name or a file's path, not int"):
        run_lockstep(3)
    with pytest.raises(ScenarioError, match="no scenario 'nosuch'"):
        run_lockstep("nosuch")
