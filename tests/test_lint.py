"""The whole tree passes ruff (its configuration is pyproject.toml's [tool.ruff]: pycodestyle,
pyflakes and a complexity limit). ruff is a test dependency: without it this test fails."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_ruff_finds_nothing():
    r = subprocess.run([sys.executable, "-m", "ruff", "check", "--no-cache", "."], cwd=ROOT,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
