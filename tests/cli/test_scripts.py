"""Every Python script in scripts/ starts (its ``--help``): a moved module or a renamed function
breaks a script the docs tell people to run, and nothing else imports them."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

SCRIPTS = sorted((Path(__file__).resolve().parents[2] / "scripts").glob("*.py"))


def test_the_scripts_folder_has_python_scripts() -> None:
    assert len(SCRIPTS) >= 3, SCRIPTS


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.name)
def test_script_starts(script: Path) -> None:
    done = subprocess.run([sys.executable, str(script), "--help"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "usage:" in done.stdout


def test_choose_min_score_refuses_a_rig_model_on_another_rig() -> None:
    """A rig model measured on another rig's scenes would silently be measured on its own (the
    script pointed only a model named 'universal' at other rigs)."""
    root = Path(__file__).resolve().parents[2]
    done = subprocess.run([sys.executable, str(root / "scripts" / "choose_min_score.py"), "--model", "shelf",
                           "--rigs", "campus", "--scenes", "1"], capture_output=True, text=True, timeout=300, cwd=root)
    assert done.returncode != 0
    assert "--rigs: shelf was trained for builtin:shelf, not for the campus rig" in done.stderr
