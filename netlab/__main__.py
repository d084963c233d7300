"""``python -m netlab check`` (can this machine run a lab?) and ``python -m netlab reap``
(remove leftovers of labs whose owner died)."""
from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m netlab", description=__doc__)
    ap.add_argument("command", choices=["check", "reap"])
    args = ap.parse_args(argv)
    from netlab.hosts import unavailable_reason

    reason = unavailable_reason()
    if reason:
        print(f"netlab: {reason}", file=sys.stderr)
        return 1
    if args.command == "check":
        print("netlab: this machine can run a lab")
        return 0
    from netlab.reaper import reap

    removed = reap()
    print(f"netlab: removed {len(removed)} leftover lab(s){': ' + ', '.join(removed) if removed else ''}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
