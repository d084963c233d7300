"""Errors that name the violated condition of the paper."""
from __future__ import annotations

__all__ = ["ParameterError", "require"]


class ParameterError(ValueError):
    """A parameter violates a condition of the paper or a sanity rule."""


def require(ok: bool, condition: str, **values: object) -> None:
    """Raise :class:`ParameterError` naming ``condition`` unless ``ok``."""
    if not ok:
        shown = ", ".join(f"{k}={v!r}" for k, v in values.items())
        raise ParameterError(f"violated: {condition}" + (f" (got {shown})" if shown else ""))
