"""ruff over the whole project: the code reads one way."""

import shutil
import subprocess

import pytest


def test_ruff_is_clean(root):
    ruff = shutil.which("ruff") or str(root / ".venv" / "bin" / "ruff")
    if not shutil.which(ruff):
        pytest.skip("ruff is not installed (pip install -e '.[test]')")
    proc = subprocess.run([ruff, "check", "--output-format", "concise", str(root)],
                          capture_output=True, text=True, cwd=root)
    assert proc.returncode == 0, proc.stdout + proc.stderr
