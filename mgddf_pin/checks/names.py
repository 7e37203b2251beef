"""Suggestions for a mistyped name (a frame, joint, robot or flag): one rule everywhere."""

from __future__ import annotations

import difflib
from collections.abc import Iterable

CUTOFF = 0.6  # difflib's similarity ratio a suggestion needs (0.4 suggested "bolt" for "baxtr")


def close_matches(name: str, options: Iterable[str], n: int = 5, cutoff: float = CUTOFF
                  ) -> list[str]:
    """Up to ``n`` distinct options close to ``name`` (difflib similarity >= ``cutoff``), best
    first; a case-insensitive exact match comes first."""
    unique = list(dict.fromkeys(str(o) for o in options))
    exact = [o for o in unique if o.lower() == name.lower() and o != name]
    rest = difflib.get_close_matches(name, [o for o in unique if o not in exact], n=n,
                                     cutoff=cutoff)
    return (exact + rest)[:n]


def close_names(name: str, options: Iterable[str], what: str = "names") -> str:
    """``"close names: a, b"``, or ``"no close name among the N"`` when nothing is close
    (never a list of names that are not close); ``what`` names the kind (``"frames"``)."""
    options = list(dict.fromkeys(str(o) for o in options))
    close = close_matches(name, options)
    if close:
        return f"close {what}: " + ", ".join(close)
    return f"none of the {len(options)} {what} is close"
