"""A background process with its stderr in a file, for the tests and bench/record.py: start it,
``wait_for`` a line in its stderr, ``stop`` it with a signal (killed if it does not stop in time)."""
from __future__ import annotations

import re
import signal
import subprocess
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


class Bg:
    def __init__(self, argv, tmp: Path, name: str, stdout=None, env: dict | None = None):
        self.name = name
        self.err_path = Path(tmp) / f"{name}.err"
        self.err = open(self.err_path, "w")
        self.proc = subprocess.Popen([str(a) for a in argv], stdout=stdout or subprocess.DEVNULL, stderr=self.err,
                                     stdin=subprocess.DEVNULL, cwd=ROOT, env=env)
        #: stop() had to kill it
        self.killed = False

    def text(self) -> str:
        return self.err_path.read_text(errors="replace")

    def wait_for(self, pattern: str, timeout: float) -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if re.search(pattern, self.text()):
                return
            if self.proc.poll() is not None:
                break
            time.sleep(0.05)
        raise AssertionError(f"{self.name}: no {pattern!r} within {timeout} s; stderr:\n{self.text()}")

    def wait(self) -> int:
        """Its exit code, once it ends by itself."""
        rc = self.proc.wait()
        self.err.close()
        return rc

    def stop(self, sig=signal.SIGTERM, timeout: float = 30) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            rc = self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            rc = self.proc.wait()
            self.killed = True
        self.err.close()
        return rc
