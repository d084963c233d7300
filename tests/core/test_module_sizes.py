"""The layout's size rules: no module over 500 lines (the packages, the scripts and the tests); in pbetc_ros and
the loop's accounting no function over 60 lines or a cyclomatic complexity over 15 (measured by ruff's mccabe
rule, C901)."""
import ast
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("pbetc_core", "msg_schemas", "pbetc_ros", "netlab")
STRICT = ("pbetc_ros", "pbetc_core/accounting")  # where the function rules hold without exception


def modules(*roots):
    for root in roots:
        yield from sorted((ROOT / root).rglob("*.py"))


def test_no_module_over_500_lines():
    long = {str(p.relative_to(ROOT)): n for p in modules(*PACKAGES, "scripts", "tests")
            if (n := len(p.read_text().splitlines())) > 500}
    assert not long, long


def test_no_function_over_60_lines():
    long = []
    for p in modules(*STRICT):
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.end_lineno - node.lineno >= 60:
                long.append(f"{p.relative_to(ROOT)}:{node.lineno} {node.name} ({node.end_lineno - node.lineno + 1})")
    assert not long, long


def test_no_function_over_complexity_15():
    ruff = shutil.which("ruff", path=str(Path(sys.executable).parent)) or shutil.which("ruff")
    if ruff is None:
        pytest.skip("ruff is not installed (the test extra)")
    proc = subprocess.run([ruff, "check", "--no-cache", "--select", "C901", "--config", "lint.mccabe.max-complexity=15",
                           "--output-format", "concise", *STRICT], cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
