"""The README's pipeline block runs top to bottom as written, on the smoke preset.

The block is the ```bash fence between ``<!-- pipeline:begin -->`` and ``<!-- pipeline:end -->``
under the README's "## Pipeline" heading. Each line is one `causalvad` command (a trailing
``# comment`` allowed); the slow test runs them in order in a temporary folder, with the
`causalvad` program replaced by ``sys.executable -m causalvad`` from this checkout, and fails on
the first non-zero exit.
"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
BEGIN, END = "<!-- pipeline:begin -->", "<!-- pipeline:end -->"
TIMEOUT_S = 1800  # per command; the whole block takes minutes on smoke


def pipeline_commands(text: str) -> list[list[str]]:
    """argv of each command in the README's pipeline block, in order."""
    heading = re.search(r"^## Pipeline\s*$", text, re.M)
    assert heading, "README.md has no '## Pipeline' heading"
    section = text[heading.end():]
    nxt = re.search(r"^## ", section, re.M)
    section = section[: nxt.start()] if nxt else section
    assert section.count(BEGIN) == 1 and section.count(END) == 1, f"the Pipeline section needs one {BEGIN} ... {END} pair"
    block = section.split(BEGIN, 1)[1].split(END, 1)[0]
    fence = re.search(r"```bash\n(.*?)```", block, re.S)
    assert fence, "no ```bash block between the pipeline markers"
    commands = []
    for line in fence.group(1).splitlines():
        argv = shlex.split(line, comments=True)
        if argv:
            commands.append(argv)
    return commands


def test_pipeline_block_is_smoke_and_complete():
    commands = pipeline_commands(README.read_text(encoding="utf-8"))
    assert commands, "the pipeline block is empty"
    bad = [" ".join(argv) for argv in commands if argv[0] != "causalvad"]
    assert not bad, f"every line of the pipeline block must be one causalvad command: {bad}"
    stages = {argv[1] for argv in commands}
    for stage in ("generate", "train", "build-dictionary", "predict", "evaluate", "interventions",
                  "audit", "audit-compare", "agent-use", "drive", "drive-compare"):
        assert stage in stages, f"the pipeline block has no `causalvad {stage}` line"
    presets = {argv[i + 1] for argv in commands for i, a in enumerate(argv[:-1]) if a == "--preset"}
    assert presets == {"smoke"}, f"the pipeline block must run on the smoke preset (found {sorted(presets)})"


@pytest.mark.slow
def test_readme_pipeline_runs_on_smoke(tmp_path):
    commands = pipeline_commands(README.read_text(encoding="utf-8"))
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [env.get("PYTHONPATH")])])
    env.setdefault("OMP_NUM_THREADS", "1")
    for number, argv in enumerate(commands, 1):
        cmd = [sys.executable, "-m", "causalvad", *argv[1:]]
        done = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=TIMEOUT_S)
        if done.returncode != 0:
            tail = (done.stdout + done.stderr)[-4000:]
            pytest.fail(f"README pipeline line {number} exited {done.returncode}: {shlex.join(argv)}\n{tail}")
