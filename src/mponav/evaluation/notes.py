"""Python warnings as the notes a user reads: one line per kind, with how many more.

Shared by the command line (every command's leftover warnings) and the evaluation code
(the warnings of each run in ``bench``), so both say them the same way.  Imports nothing.
"""

from __future__ import annotations

__all__ = ["QUIET_WARNINGS", "warning_notes"]

#: warnings a user never needs to see (Python hides them by default too)
QUIET_WARNINGS = (DeprecationWarning, PendingDeprecationWarning, ImportWarning, ResourceWarning)


def warning_notes(caught) -> list[str]:
    """One line per warning category of ``caught`` (``warnings.catch_warnings(record=True)``):
    the first message on one line and how many more there were."""
    by_kind: dict[str, list[str]] = {}
    for w in caught:
        if issubclass(w.category, QUIET_WARNINGS):
            continue
        by_kind.setdefault(w.category.__name__, []).append(" ".join(str(w.message).split()))
    return [f"{kind}: {msgs[0]}" + (f" ({len(msgs) - 1} more like it)" if len(msgs) > 1 else "")
            for kind, msgs in by_kind.items()]
