"""The test files that run in a process of their own (`conftest.ISOLATED`), each as one
pytest run whose every test must pass."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
from conftest import ISOLATED, ROOT


@pytest.mark.parametrize("path", ISOLATED)
def test_an_isolated_file_passes_in_its_own_process(path):
    proc = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-p", "no:xdist",
         str(ROOT / "tests" / path)],
        cwd=ROOT, env={**os.environ, "LUMO_ISOLATED": "1"}, capture_output=True,
        text=True, timeout=1800)
    assert proc.returncode == 0, proc.stdout[-6000:] + proc.stderr[-2000:]
    assert " passed" in proc.stdout.splitlines()[-1], proc.stdout[-2000:]
