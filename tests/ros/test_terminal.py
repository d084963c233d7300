"""`pbetc demo` on a real terminal: the live line and, with --foxglove, the address to open."""
import os
import re
import sys

from tests.terminal import run_on_terminal


def test_demo_live_line_and_foxglove_address(tmp_path, domain_id):
    # at most real time (a lockstep cap): the 4 s run lasts at least 4 s, so statuses (every 0.5 s) reach the live
    # line after the watcher has discovered the plant, however fast this machine is; tqdm refreshes at every status
    env = {**os.environ, "ROS_DOMAIN_ID": str(domain_id), "TQDM_MININTERVAL": "0", "TQDM_MINITERS": "0"}
    code, screen = run_on_terminal([sys.executable, "-m", "pbetc_core.cli", "demo", "--horizon", "4",
                                    "--real-time-factor", "1", "--no-record",
                                    "--sensor-period", "0.01", "--foxglove", "--foxglove-port", "0",
                                    "--out", str(tmp_path / "out")],
                                   timeout=300, env=env)
    assert code == 0, screen[-3000:]
    address = re.search(r"Foxglove live view on ws://127\.0\.0\.1:(\d+)", screen)
    assert address and int(address.group(1)) > 0, screen[-3000:]
    lines = re.findall(r"p-cetc: +[0-9.]+%\|[^|]*\| [^\r\n]*", screen)
    assert lines, screen[-3000:]
    fields = lines[-1]
    for key in ("t=", "/4 s", "rtf=", "updates=", "V/barrier=", "lost=0"):
        assert key in fields, fields
    assert any(re.search(r"rtf=\d", line) for line in lines), lines[-5:]  # a measured real-time factor
    assert "reduction factor" in screen and "Traceback" not in screen
