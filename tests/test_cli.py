# SPDX-License-Identifier: MIT
"""The `lgp` command line: entry point, help, one-line errors."""

import subprocess
import sys

from lagrangian_gp.cli import main


def test_cli_errors_are_one_line(capsys):
    assert main(["reproduce", "fig99"]) == 2
    err = capsys.readouterr().err
    assert "unknown experiment" in err and len(err.strip().splitlines()) == 1
    assert main(["reproduce", "--list"]) == 0
    assert "fig4" in capsys.readouterr().out


def test_entry_point_help():
    r = subprocess.run([sys.executable, "-m", "lagrangian_gp", "reproduce", "--help"], capture_output=True, text=True)
    assert r.returncode == 0 and "lgp reproduce fig4" in r.stdout
