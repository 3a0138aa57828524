"""The layout's one rule: dependencies run codegen <- groundstation <- hil, never upward."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
ORDER = ("codegen", "groundstation", "hil")
UPWARD = {"codegen": ("groundstation", "hil"), "groundstation": ("hil",), "hil": ()}


def _modules(package):
    for path in sorted((ROOT / package).rglob("*.py")):
        parts = path.relative_to(ROOT).with_suffix("").parts
        yield path, ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path):
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield node.module


@pytest.mark.parametrize("package", ORDER)
def test_no_module_imports_a_package_above_its_own(package):
    bad = [
        (str(p.relative_to(ROOT)), name)
        for p, _ in _modules(package)
        for name in _imports(p)
        if name.split(".")[0] in UPWARD[package]
    ]
    assert not bad


def test_importing_the_pipeline_loads_no_mavlink_and_no_upper_package():
    """Every codegen module but the command line, in one fresh interpreter: after each import no
    pymavlink, hil or groundstation module is loaded. What importing one module loads is a subset of
    what importing all of them loads, so one interpreter proves it of each module alone."""
    mods = [m for _, m in _modules("codegen") if m != "codegen.cli"]
    code = (
        "import importlib, sys\n"
        "for m in sys.argv[1:]:\n"
        "    importlib.import_module(m)\n"
        "    bad = sorted(k for k in sys.modules if k.split('.')[0] in ('pymavlink', 'hil', 'groundstation'))\n"
        "    if bad:\n"
        "        print(m, 'loads', ' '.join(bad))\n"
        "        break\n"
    )
    r = subprocess.run([sys.executable, "-c", code, *mods], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == ""
    assert len(mods) > 20


def test_each_package_registers_its_own_subcommands():
    from codegen.cli import build_parser

    sub = next(a for a in build_parser()._actions if a.dest == "command")
    assert list(sub.choices) == [
        "design",
        "generate",
        "gcs",
        "mavproxy-modes",
        "sitl",
        "hil",
        "identify",
        "prove",
        "campaign",
    ]


def test_the_architecture_page_names_every_job_the_firmware_shell_includes_in_its_order():
    import re

    shell = (ROOT / "firmware_templates" / "shell" / "fc_main.c.j2").read_text()
    included = re.findall(r'\{% include "shell/(fc/\w+)\.c\.j2" %\}', shell)
    page = re.sub(r"\s+", " ", (ROOT / "docs" / "architecture.md").read_text())
    named = re.findall(r"`(fc/\w+)`", page.split("includes one template per job")[1].split("the board layer")[0])
    assert named == included and len(included) == len(list((ROOT / "firmware_templates/shell/fc").glob("*.j2")))


def test_the_parsers_table_holds_the_messages_the_shell_handles_and_no_other():
    """TAKEN_MESSAGES (the parser's table) against the shell's handlers: each ``case`` of a message
    id and each comparison of a frame's id with one."""
    import re

    from codegen.render.shell import TAKEN_MESSAGES

    text = "".join(p.read_text() for p in (ROOT / "firmware_templates" / "shell").rglob("*.c.j2"))
    handled = set(re.findall(r"(?:case |msgid [!=]= )MAVLINK_MSG_ID_(\w+)", text))
    assert "HIL_SENSOR" in handled and "PARAM_SET" in handled
    assert sorted(TAKEN_MESSAGES) == sorted(handled)


FUNCTION_LINES, TEMPLATE_LINES = 80, 400


def _tracked(pattern):
    out = subprocess.run(["git", "ls-files", pattern], cwd=ROOT, capture_output=True, text=True, check=True)
    return [ROOT / p for p in out.stdout.split()]


def test_no_function_is_over_80_lines_without_a_reason_beside_it():
    """A function longer than 80 lines carries a ``# size:`` comment on the line above it (or
    above its decorators) that says why it is one piece."""
    unexplained = []
    for path in _tracked("*.py"):
        lines = path.read_text().splitlines()
        for node in ast.walk(ast.parse("\n".join(lines))):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                if node.end_lineno - node.lineno + 1 <= FUNCTION_LINES:
                    continue
                first = min([node.lineno, *(d.lineno for d in node.decorator_list)])
                if not lines[first - 2].strip().startswith("# size: "):
                    unexplained.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.name}")
    assert not unexplained, unexplained


def test_no_template_is_over_400_lines_without_a_reason_at_its_top():
    unexplained = []
    for path in _tracked("firmware_templates/*.j2"):
        lines = path.read_text().splitlines()
        if len(lines) > TEMPLATE_LINES and not any("{# size: " in ln for ln in lines[:3]):
            unexplained.append(f"{path.relative_to(ROOT)} ({len(lines)} lines)")
    assert not unexplained, unexplained
