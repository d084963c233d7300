"""The live status line (pbetc_core.output.Progress, tqdm): on a terminal only, never with --quiet."""
import io
import os
import re
import subprocess
import sys

import pytest

from pbetc_core.output import Progress
from tests.terminal import run_on_terminal

pytestmark = pytest.mark.slow  # runs pbetc on a pseudo-terminal: make test-fast leaves it out

TABLE = [sys.executable, "-m", "pbetc_core.cli", "table", "--horizon", "100"]


def test_table_shows_its_cell_on_a_terminal():
    # tqdm's own settings (pbetc_core.output.Progress): a refresh at every call, so what is drawn does not depend
    # on how fast this machine runs the cells
    env = {**os.environ, "TQDM_MININTERVAL": "0", "TQDM_MINITERS": "0"}
    code, screen = run_on_terminal(TABLE, timeout=300, env=env)
    assert code == 0, screen
    cells = re.findall(r"cell (\d+)/21: (?:CETC|PETC|STC) c=[0-9.e+-]+", screen)
    assert sorted(set(map(int, cells))) == list(range(1, 22)), screen[-2000:]
    assert [int(c) for c in cells] == sorted(int(c) for c in cells)  # in order, each cell once on its way
    assert "%|" in screen and "\r" in screen  # a refreshing bar
    assert "Table 1: average dwell times" in screen


def test_no_line_when_piped_or_quiet():
    short = TABLE[:-1] + ["10"]  # (what is not shown does not need a long run)
    piped = subprocess.run(short, capture_output=True, text=True, timeout=300)
    assert piped.returncode == 0 and "cell " not in piped.stdout + piped.stderr and "\r" not in piped.stderr
    code, screen = run_on_terminal(short + ["--quiet"], timeout=300, env=dict(os.environ))
    assert code == 0 and "cell " not in screen and "Table 1: average dwell times" in screen


def test_progress_call_signature_and_fields():
    out = io.StringIO()
    p = Progress(out, enabled=True)
    p("run", 0.25, updates=3, lost=0)
    p("run", 0.5)
    p.done()
    text = out.getvalue()
    assert "run" in text and "updates=3" in text and "lost=0" in text
    quiet = io.StringIO()
    q = Progress(quiet)  # a StringIO is no terminal: off
    q("run", 0.5, updates=1)
    q.done()
    assert not q.enabled and quiet.getvalue() == ""
