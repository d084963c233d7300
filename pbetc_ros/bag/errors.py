"""The one error of the bag package."""
from __future__ import annotations

__all__ = ["BagError"]


class BagError(Exception):
    """A bag that cannot be written, read or repaired; the message is one line."""
