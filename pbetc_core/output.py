"""What every pbetc command writes: strict JSON files and a progress line on a terminal.

JSON has no NaN or Infinity: :func:`strict_json` turns them into ``null`` (documented
wherever a value can be undefined, e.g. a dwell time with fewer than two events),
numpy scalars and arrays into plain numbers and lists, and :func:`write_json`
refuses anything else that is not JSON (``allow_nan=False``), atomically.
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
from enum import Enum
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from tqdm import tqdm

__all__ = ["strict_json", "write_json", "write_text_atomic", "Progress"]


def strict_json(value: Any) -> Any:
    """``value`` as plain JSON types: NaN/Inf -> None, numpy -> Python, dataclasses and tuples -> dicts, lists."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return strict_json(dataclasses.asdict(value))
    if isinstance(value, dict):
        return {str(k): strict_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [strict_json(v) for v in value]
    if isinstance(value, np.ndarray):
        return strict_json(value.tolist())
    if isinstance(value, Enum):
        return strict_json(value.value)
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    if value is None or isinstance(value, str):
        return value
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON-serialisable: {type(value).__name__}")


def write_text_atomic(path: str | Path, text: str, fsync: bool = False) -> None:
    """Write ``text`` to ``path`` through a temporary sibling and a rename: a reader never sees half a file.

    ``fsync``: also force it to disk before the rename (what a crash must not lose).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(text)
        if fsync:
            f.flush()
            os.fsync(f.fileno())
    os.replace(tmp, path)


def write_json(path: str | Path, payload: Any) -> None:
    """Write ``strict_json(payload)`` to ``path`` atomically (no NaN/Infinity tokens: they become null)."""
    write_text_atomic(path, json.dumps(strict_json(payload), indent=2, allow_nan=False) + "\n")


class Progress:
    """One refreshing status line on a terminal (a tqdm bar); silent unless both stdout and the stream are
    terminals (``enabled=None``), or when ``enabled=False`` (a command's ``--quiet``).

    ``progress(label, fraction, **fields)`` moves the bar to ``fraction`` of the work under
    ``label`` and shows ``fields`` (e.g. ``updates=7``) after it; ``done()`` removes the line.
    tqdm's environment variables apply (``TQDM_MININTERVAL``, default 0.1 s between refreshes; ``TQDM_MINITERS=0``
    with ``TQDM_MININTERVAL=0``: a refresh at every call).
    """

    def __init__(self, stream: IO[str] | None = None, enabled: bool | None = None) -> None:
        self.stream = sys.stderr if stream is None else stream
        self.enabled = self.on_terminal(self.stream) if enabled is None else enabled
        self._bar: tqdm[Any] | None = None

    @staticmethod
    def on_terminal(stream: IO[str]) -> bool:
        """Whether both stdout and ``stream`` are terminals (a redirected or piped output gets no live line)."""
        def tty(s: IO[str] | None) -> bool:
            try:
                return s is not None and s.isatty()
            except (AttributeError, ValueError):  # closed or detached
                return False

        return tty(sys.stdout) and tty(stream)

    def __call__(self, label: str, fraction: float, **fields: Any) -> None:
        if not self.enabled:
            return
        bar = self._bar
        fraction = min(max(fraction, 0.0), 1.0)
        if bar is None:  # the first display already shows the fields
            from tqdm import tqdm

            self._bar = tqdm(total=1.0, initial=fraction, desc=label, postfix=fields or None, file=self.stream,
                             leave=False, dynamic_ncols=True,
                             bar_format="{desc}: {percentage:5.1f}%|{bar:20}| {elapsed}<{remaining}{postfix}")
            return
        if bar.desc != label:
            bar.set_description_str(label, refresh=False)
        if fields:
            bar.set_postfix(fields, refresh=False)
        bar.update(fraction - bar.n)

    def done(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
