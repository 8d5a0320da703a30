"""Every command the README's quick start and main commands and docs/usage.md promise runs as
written: each program exists, each subcommand and each `--flag` a line uses is in that
subcommand's `--help`, and the short ones (`--dry-run`) run. A flag renamed in the code and not
in the docs fails here."""

import os
import re
import subprocess
import sys

import pytest
from conftest import LEARNER, ROOT

PAGES = {"README.md": ("## Quick start", "## Read on"), "docs/usage.md": (None, None)}
PYTHON = ROOT / ".venv" / "bin" / "python"


def fenced_commands(page: str, start, end) -> list:
    """Shell lines of the page's unlabelled fenced blocks (between `start` and `end` headings),
    continuations joined and trailing comments dropped."""
    text = (ROOT / page).read_text()
    if start:
        text = text[text.index(start) : text.index(end)]
    commands, label, block = [], None, []
    for raw in text.splitlines():
        if raw.startswith("```"):
            if label is None:
                label, block = raw[3:].strip(), []
                continue
            if label == "":
                for line in "\n".join(block).replace("\\\n", " ").splitlines():
                    line = re.sub(r"\s+#\s.*$", "", line).strip()
                    if line:
                        commands.append(line)
            label = None
        elif label is not None:
            block.append(raw)
    return commands


def all_commands():
    return [(page, c) for page, (s, e) in PAGES.items() for c in fenced_commands(page, s, e)]


def program(words: list):
    """The program to ask for `--help` and the words that name the subcommand."""
    exe = words[0]
    if exe == "target/release/valex-learner":
        return [str(LEARNER)], words[1:2]
    if exe in (".venv/bin/valex", ".venv/bin/valex-actor"):
        return [str(ROOT / exe)], words[1:2] if exe.endswith("valex") else []
    if exe == ".venv/bin/python" and words[1].startswith(("bench/", "tools/dev/")):
        return [str(PYTHON), words[1]], []
    return None, None


def flags(words: list) -> set:
    return {w.split("=")[0] for w in words if w.startswith("--")}


def help_text(cmd: list) -> str:
    env = {**os.environ, "VALEX_PYTHON": str(PYTHON)}
    r = subprocess.run([*cmd, "--help"], capture_output=True, text=True, timeout=120, cwd=ROOT, env=env)
    assert r.returncode == 0, f"{' '.join(cmd)} --help: exit {r.returncode}\n{r.stderr[-2000:]}"
    return r.stdout


def test_the_pages_hold_the_commands_they_promise():
    commands = all_commands()
    assert ("README.md", "./scripts/quickstart.sh") in commands and ("README.md", "./scripts/test.sh") in commands
    assert sum(c.startswith("target/release/valex-learner") for _, c in commands) >= 8, commands
    assert sum(c.startswith(".venv/bin/valex ") for _, c in commands) >= 8, commands


@pytest.mark.parametrize("page,line", all_commands())
def test_a_documented_command_runs_as_written(learner_bin, page, line):
    words = line.split()
    words = words[1:] if words[0] == "sudo" else words
    if words[0].startswith("./scripts/"):
        script = ROOT / words[0]
        assert os.access(script, os.X_OK), f"{page}: {words[0]} is not executable"
        subprocess.run(["bash", "-n", str(script)], check=True)
        return
    if words[0] in ("cargo", "tensorboard") or words[1:3] == ["-m", "pytest"]:
        pytest.skip(f"{words[0]} {words[1]}: run by scripts/test.sh, or not a dependency")
    base, sub = program(words)
    assert base is not None, f"{page}: no check knows the program of {line!r}"
    if len(base) == 2 and "argparse" not in (ROOT / words[1]).read_text():
        # A benchmark without options: --help would run it; that it compiles is what is checked.
        subprocess.run([sys.executable, "-m", "py_compile", str(ROOT / words[1])], check=True)
        assert not flags(words), f"{page}: {line!r} passes flags to a script without options"
        return
    text = help_text(base + sub)
    missing = sorted(f for f in flags(words) if f not in text)
    assert not missing, f"{page}: {line!r}: {missing} not in `{' '.join(words[:1] + sub)} --help`"
    if "--dry-run" in words:
        r = subprocess.run([*base, *words[len(base) :]], capture_output=True, text=True, timeout=300, cwd=ROOT)
        assert r.returncode == 0, f"{line}: exit {r.returncode}\n{r.stderr[-2000:]}"
