"""The command line's entry point: the top-level help lists every command without importing
them (torch's import alone takes seconds), and a command's own arguments are still there."""

from __future__ import annotations

import subprocess
import sys

import pytest

from fastervoxelpose.cli import COMMANDS, build_parser

_PROBE = """
import sys
from fastervoxelpose.cli import main
try:
    main({argv!r})
except SystemExit:
    pass
print("TORCH" if "torch" in sys.modules else "NO TORCH")
"""


def test_the_top_level_help_lists_every_command_without_importing_torch():
    out = subprocess.run([sys.executable, "-c", _PROBE.format(argv=["--help"])], capture_output=True, text=True,
                         check=True).stdout
    assert out.strip().endswith("NO TORCH")
    for name in COMMANDS:
        assert name in out


def test_a_command_gets_its_own_arguments_and_only_its_own():
    assert build_parser("infer").parse_args(["infer", "--rig", "rig.toml"]).rig == "rig.toml"
    with pytest.raises(SystemExit):
        build_parser("calib").parse_args(["infer", "--rig", "rig.toml"])  # infer's options were not added
