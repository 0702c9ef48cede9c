"""tools.sweep as a command: a bad mission is one line on stderr and exit 2, no traceback."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from tests import ROOT


def test_the_command_line_prints_one_line_not_a_traceback(tmp_path: Path) -> None:
    missing = tmp_path / "missing.toml"
    proc = subprocess.run(
        [sys.executable, "-m", "tools.sweep", "--figure", "5", "--out", str(tmp_path / "o"),
         "--mission", str(missing), "--quiet"],
        cwd=ROOT, capture_output=True, text=True, timeout=120, check=False,
    )
    assert proc.returncode == 2
    assert proc.stderr == f"sweep: {missing}: (file): cannot read: No such file or directory\n"
