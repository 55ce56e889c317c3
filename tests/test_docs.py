"""Every Python example in the README runs as written."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
EXAMPLES = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


@pytest.mark.parametrize("index", range(len(EXAMPLES)))
def test_readme_python_examples_run(index, capsys):
    exec(compile(EXAMPLES[index], f"README.md example {index}", "exec"), {})
    assert capsys.readouterr().out.strip() == "(15, 80, 80) (2, 15, 20) (1, 3, 15, 64, 64)"


def test_readme_gives_the_two_commands_and_ci_runs_the_test_command():
    text = README.read_text()
    assert "bash scripts/setup.sh && .venv/bin/fastervoxelpose demo --out demo_out" in text
    assert "bash scripts/test.sh" in text
    ci = (README.parent / ".ci" / "run").read_text()
    assert "scripts/test.sh" in ci
