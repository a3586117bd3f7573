"""The one rule between the rooms: plant and tcm meet only as CAN frames through dbc."""
import ast
import pathlib
import shutil
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _imports(pkg: str) -> set[str]:
    found = set()
    for f in (ROOT / pkg).rglob("*.py"):
        tree = ast.parse(f.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                found |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                found.add(node.module.split(".")[0])
    return found


@pytest.mark.parametrize("pkg,forbidden", [("plant", {"tcm", "hil"}), ("tcm", {"plant", "hil"}),
                                           ("dbc", {"plant", "tcm", "hil"})])
def test_no_import_across_rooms(pkg, forbidden):
    assert not (_imports(pkg) & forbidden), f"{pkg} imports {_imports(pkg) & forbidden}"


def test_import_linter_contracts():
    exe = shutil.which("lint-imports", path=str(pathlib.Path(sys.executable).parent)) or shutil.which("lint-imports")
    if exe is None:
        pytest.skip("import-linter is not installed (pip install -e .[test])")
    p = subprocess.run([exe], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "5 kept, 0 broken" in p.stdout


def test_cli_quiet_on_a_closed_pipe_and_on_ctrl_c_at_start_up():
    """`dct-hil scenarios | head -1` prints no error; a Ctrl-C while the command line still imports
    (numba, python-can) ends with 130 and one line, no traceback."""
    import shutil
    import signal
    import subprocess
    import time
    import sys
    from pathlib import Path
    beside = Path(sys.executable).parent / "dct-hil"      # the venv's console script
    exe = str(beside) if beside.exists() else shutil.which("dct-hil")
    if exe is None:
        import pytest
        pytest.skip("dct-hil is not installed as a console script here")
    r = subprocess.run(f"{exe} scenarios | head -1", shell=True, capture_output=True, text=True, timeout=60)
    assert r.stdout.startswith("case1") and r.stderr == ""
    # a real Ctrl-C early in the start-up: never a traceback (a library's bare except may swallow
    # it during its own import, then the command simply runs: 0)
    p = subprocess.Popen([exe, "params"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    time.sleep(0.2)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert "Traceback" not in err
    assert (p.returncode, err.strip()) in ((130, "dct-hil: interrupted"), (0, ""))
    # the guard itself, deterministically: the interrupt arrives while hil.cli is imported
    code = (
        "import sys, importlib.abc\n"
        "class Boom(importlib.abc.MetaPathFinder):\n"
        "    def find_spec(self, name, path, target=None):\n"
        "        if name == 'hil.cli':\n"
        "            raise KeyboardInterrupt\n"
        "sys.meta_path.insert(0, Boom())\n"
        "from hil._entry import main\n"
        "sys.exit(main())\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 130 and r.stderr.strip() == "dct-hil: interrupted"


def test_every_package_is_in_the_wheel():
    """pyproject lists the packages by hand (setuptools packages =): every folder of ours with an
    __init__.py must be among them, or an installed wheel lacks it."""
    import tomllib
    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {".".join(p.parent.relative_to(ROOT).parts) for room in ("dbc", "plant", "tcm", "hil")
             for p in (ROOT / room).rglob("__init__.py") if "__pycache__" not in p.parts}
    assert found == listed, f"not listed: {sorted(found - listed)}; listed but absent: {sorted(listed - found)}"
