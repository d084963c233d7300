"""A process that owns a lab, for the teardown tests: ``python lab_owner.py MODE``.

Starts a lab of three hosts with a sleeping process in each (and a shell with a background
grandchild in one), prints one JSON line describing it, then: ``wait`` blocks until a signal;
``raise`` raises; ``crash`` starts a program that exits at once and raises as a launcher would.
"""
import json
import sys
import time

from netlab import Lab

SLEEP = [sys.executable, "-c", "import time; time.sleep(120)"]


def main(mode: str) -> int:
    with Lab(["plant", "controller", "monitor"]) as lab:
        kids = [lab.popen(h, SLEEP) for h in lab.hosts]
        kids.append(lab.popen("plant", ["sh", "-c", "sleep 120 & wait"]))
        print(json.dumps({"lab_id": lab.lab_id, "inodes": lab.netns_inodes(), "switch_pid": lab.switch_pid,
                          "children": [k.pid for k in kids]}), flush=True)
        if mode == "wait":
            while True:
                time.sleep(1)
        if mode == "crash":
            node = lab.popen("controller", [sys.executable, "-c", "raise SystemExit(3)"])
            if node.wait(timeout=30) != 0:
                raise RuntimeError(f"node failed to start: exit {node.returncode}")
        raise RuntimeError("owner failed mid-run")


if __name__ == "__main__":
    try:
        sys.exit(main(sys.argv[1]))
    except KeyboardInterrupt:
        sys.exit(130)
