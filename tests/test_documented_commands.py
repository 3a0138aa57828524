"""Every command in README.md and docs/*.md works as written.

The fenced ``sh`` blocks are read as a shell reads them (continuations joined, comments dropped).
Each command is then checked by what it is:

- ``lqigdg``: its arguments parse with the command line's own parser, every rig spec and
  uncertainty table it names exists, and it is written with the README's ``.venv/bin/`` prefix.
  The fast ones (:data:`RUN`) run in full, in a scratch directory that sees the repository's
  ``configs/``, with the exit status the text promises ("exits 2" in its comment, else 0);
- ``.venv/bin/python FILE`` / ``-c CODE``: the file exists and the code compiles and imports;
- ``make T``: the Makefile has the target;
- anything else: the program exists, or it needs hardware this machine has not (:data:`HARDWARE`).

A renamed option, a removed file or a command that stopped working then fails here.
"""

import ast
import importlib
import importlib.util
import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from codegen.cli import build_parser

from conftest import ROOT

DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
VENV = Path(sys.executable).parent
#: placeholders the text explains in words, and what stands for them here
PLACEHOLDERS = {"RIG.toml": "configs/default.toml", "RIG_ID.toml": "out/RIG_ID.toml"}
#: programs for a board on the bench: not on this machine, and not needed by the tests
HARDWARE = {"st-flash": "flashes a NUCLEO over ST-LINK", "openocd": "flashes a NUCLEO over ST-LINK"}
#: lqigdg commands that run in full here (each takes seconds), by their first two words and a word they hold
RUN = [
    ("design", "configs/default.toml"),
    ("design", "configs/paper.toml"),
    ("generate", "-o"),
    ("hil", "--budget"),
    ("hil", "--list-targets"),
]


def _commands():
    """``(file, line, text, comment)`` of every command in a fenced sh block."""
    out = []
    for doc in DOCS:
        text = doc.read_text()
        for block in re.finditer(r"```(?:sh|bash)\n(.*?)```", text, re.S):
            first = text[: block.start()].count("\n") + 2
            lines = block.group(1).split("\n")
            k = 0
            while k < len(lines):
                start, cmd = k, lines[k]
                while True:
                    if cmd.endswith("\\"):
                        k += 1
                        cmd = cmd[:-1] + " " + lines[k].strip()
                        continue
                    try:
                        words = shlex.split(cmd, comments=True)
                        break
                    except ValueError:  # a quoted string that goes on to the next line
                        k += 1
                        cmd += "\n" + lines[k]
                k += 1
                if words and words[-1] == "&":  # in the background: the command is the same
                    words = words[:-1]
                if words:
                    comment = cmd.split(" # ", 1)[1] if " # " in cmd else ""
                    out.append((doc.relative_to(ROOT).as_posix(), first + start, cmd, words, comment))
    return out


COMMANDS = _commands()


def _id(c):
    return f"{c[0]}:{c[1]}"


def test_the_documents_hold_commands_of_every_kind():
    kinds = {c[3][0] for c in COMMANDS}
    assert {".venv/bin/lqigdg", ".venv/bin/python", "make"} <= kinds, kinds
    assert len([c for c in COMMANDS if c[3][0] == ".venv/bin/lqigdg"]) > 30


def _lqigdg_args(words):
    return [PLACEHOLDERS.get(w, w) for w in words[1:]]


@pytest.mark.parametrize("command", COMMANDS, ids=_id)
def test_a_documented_command_is_one_that_works_here(command):
    where, _, text, words, _ = command
    program = words[0]
    if program in ("lqigdg", "python", "python3", "pytest"):
        pytest.fail(f"{where}: {text!r} is written without the README's .venv/bin/ prefix")
    if program == ".venv/bin/lqigdg":
        args = _lqigdg_args(words)
        try:
            parsed = build_parser().parse_args(args)
        except SystemExit:
            pytest.fail(f"{where}: {text!r} does not parse")
        for name in ("config",):
            value = getattr(parsed, name, None)
            assert value is None or (ROOT / value).is_file(), f"{where}: {value} does not exist"
        for vary in getattr(parsed, "vary", []) or []:
            assert "=" in vary or (ROOT / vary).is_file(), f"{where}: --vary {vary} does not exist"
        return
    if program == ".venv/bin/python":
        if words[1] == "-m":
            assert importlib.util.find_spec(words[2]) is not None, f"{where}: no module {words[2]}"
        elif words[1] == "-c":
            tree = ast.parse(words[2])
            for node in ast.walk(tree):
                if isinstance(node, ast.ImportFrom):
                    module = importlib.import_module(node.module)
                    for alias in node.names:
                        assert hasattr(module, alias.name), f"{where}: {node.module} has no {alias.name}"
        else:
            assert (ROOT / words[1]).is_file(), f"{where}: {words[1]} does not exist"
            compile((ROOT / words[1]).read_text(), words[1], "exec")
        return
    if program == "make":
        targets = re.findall(r"(?m)^([\w-]+):", (ROOT / "Makefile").read_text())
        assert words[1] in targets, f"{where}: the Makefile has no target {words[1]}"
        return
    if program.startswith("(") or program == "cd":  # a subshell or a directory: its parts are checked as text
        return
    if program in HARDWARE:
        return
    found = (ROOT / program).is_file() if "/" in program else shutil.which(program) is not None
    assert found, f"{where}: {program} is not installed by make test"


def _expected_status(comment):
    m = re.search(r"exits (\d+)", comment)
    return int(m.group(1)) if m else 0


FULL = [c for c in COMMANDS if c[3][0] == ".venv/bin/lqigdg" and any(c[3][1] == a and b in c[3] for a, b in RUN)]


def test_the_commands_run_in_full_are_in_the_documents():
    assert {(c[3][1]) for c in FULL} == {a for a, _ in RUN}


@pytest.mark.parametrize("command", FULL, ids=_id)
def test_a_fast_documented_command_runs_as_written(command, tmp_path):
    where, _, text, words, comment = command
    (tmp_path / "configs").symlink_to(ROOT / "configs")
    env = {**os.environ, "HOME": str(tmp_path)}
    r = subprocess.run(
        [str(VENV / "lqigdg"), *_lqigdg_args(words)], capture_output=True, text=True, timeout=300, cwd=tmp_path, env=env
    )
    want = _expected_status(comment)
    assert r.returncode == want, f"{where}: {text!r} exited {r.returncode}, the text says {want}\n{r.stderr}"
    if want:
        assert r.stderr.strip().splitlines()[-1].startswith("lqigdg: "), r.stderr  # its last line names why
    else:
        assert r.stdout.strip(), f"{where}: {text!r} printed nothing"


def _inline():
    """``(file, subcommand, option)`` of every option in an inline ``lqigdg SUB …`` span of the prose."""
    out = []
    for doc in DOCS:
        for span in re.findall(r"`(?:\.venv/bin/)?lqigdg ([a-z-]+)([^`]*)`", doc.read_text()):
            out += [(doc.relative_to(ROOT).as_posix(), span[0], o) for o in re.findall(r"--[a-z][a-z-]*", span[1])]
    return out


def test_every_option_named_in_the_prose_is_one_its_subcommand_has():
    sub = next(a for a in build_parser()._actions if a.dest == "command").choices
    named = _inline()
    assert len(named) > 20
    wrong = [
        f"{where}: lqigdg {cmd} {opt}"
        for where, cmd, opt in named
        if cmd not in sub or opt not in sub[cmd]._option_string_actions
    ]
    assert not wrong, wrong


def test_the_operation_counts_quoted_in_the_text_are_the_generated_cores():
    """docs/fixed-point.md quotes the default rig's counts; the golden core holds them
    (tests/test_golden.py: the golden is what generate writes; tests/test_opcount.py: the
    printed counts are what the C executes)."""
    text = re.sub(r"\s+", " ", (ROOT / "docs" / "fixed-point.md").read_text())
    golden = re.sub(r"\s*\n \*\s*", " ", (ROOT / "tests/golden/default/fixed/core/lqg_ekf.c").read_text())
    quoted = re.findall(r'"(Per (?:call|scalar)[^"]*)"', text)
    assert len(quoted) >= 2, quoted
    for q in quoted:
        assert q in golden, f"docs/fixed-point.md quotes {q!r}, which the default core does not say"
