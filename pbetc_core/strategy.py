"""The trigger strategy as a value: regular or performance-barrier, CETC/PETC/STC, robust or not.

Parsed once from its name (``"p-petc"``) and passed around as an object, so no
caller slices strategy strings. ``r-*`` is the regular trigger, whose c is 0
(Remark 5); ``p-*`` is the performance-barrier trigger (mgw) with c >= 0; the
robust variant uses max{0, W} (mgwd), (ggld).
"""
from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

from .validation import ParameterError

__all__ = ["Family", "Strategy", "STRATEGIES"]


class Family(str, Enum):
    """How events are decided: continuously (mgw), periodically (petwq) or self-triggered (stss)."""

    CETC = "cetc"
    PETC = "petc"
    STC = "stc"


@dataclass(frozen=True)
class Strategy:
    """One of the six triggers of Section 3, optionally robust."""

    family: Family
    performance: bool
    robust: bool = False

    @classmethod
    def parse(cls, name: str, robust: bool = False) -> Strategy:
        """``"p-cetc"``, ``"r-stc"``, ... (a ``"-robust"`` suffix sets ``robust``)."""
        text = str(name).strip().lower()
        if text.endswith("-robust"):
            text, robust = text[: -len("-robust")], True
        kind, _, family = text.partition("-")
        if kind not in ("r", "p") or family not in {f.value for f in Family}:
            raise ParameterError(f"unknown strategy {name!r}; choose one of {', '.join(STRATEGIES)}")
        return cls(Family(family), kind == "p", bool(robust))

    @classmethod
    def for_c(cls, family: Family | str, c: float, robust: bool = False) -> Strategy:
        """The Table 1 convention: c = 0 is the regular trigger, c > 0 the performance-barrier one."""
        return cls(Family(family), c > 0, robust)

    @property
    def name(self) -> str:
        """``"p-cetc"`` etc., without the robust flag (the config key ``trigger.strategy``)."""
        return ("p-" if self.performance else "r-") + self.family.value

    @property
    def label(self) -> str:
        """``"P-CETC"``, ``"R-STC (robust)"``: for titles and tables."""
        return self.name.upper() + (" (robust)" if self.robust else "")

    @property
    def is_periodic(self) -> bool:
        return self.family is Family.PETC

    @property
    def is_self_triggered(self) -> bool:
        return self.family is Family.STC

    def effective_c(self, c: float) -> float:
        """c of the trigger: 0 for the regular strategies (Remark 5)."""
        return float(c) if self.performance else 0.0

    def regular(self) -> Strategy:
        """The regular (c = 0) trigger of the same family (Remark 5)."""
        return Strategy(self.family, False, self.robust)

    def __str__(self) -> str:
        return self.name + ("-robust" if self.robust else "")


STRATEGIES: tuple[str, ...] = tuple(f"{kind}-{family.value}" for family in Family for kind in ("r", "p"))
"""The strategy names, in the order r-cetc, p-cetc, r-petc, p-petc, r-stc, p-stc."""
