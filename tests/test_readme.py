"""The README stays true: its quick start has exactly two commands, its example runs."""

import re
from pathlib import Path

README = (Path(__file__).resolve().parents[1] / "README.md").read_text()


def test_quick_start_is_two_commands_and_ci_runs_the_test_one():
    block = README.split("## Quick start", 1)[1].split("```bash", 1)[1].split("```", 1)[0]
    cmds = [line for line in block.strip().splitlines() if line.strip()]
    assert len(cmds) == 2
    assert "sandbox run setup1" in cmds[0]
    test_cmd = cmds[1].split("&&")[-1].strip()
    ci = (Path(__file__).resolve().parents[1] / ".ci" / "run").read_text()
    assert test_cmd in ci


def test_python_example_runs(capsys):
    code = re.search(r"```python\n(.*?)```", README, re.S).group(1)
    code = code.replace("duration_s=50.0", "duration_s=2.0")  # keep the test short
    exec(compile(code, "README.md", "exec"), {})
    err, energy = (float(v) for v in capsys.readouterr().out.split())
    assert abs(err) < 2e-3 and energy > 0
