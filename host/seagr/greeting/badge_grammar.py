"""The one badge-id grammar shared by the attendee registry and the badge reader: an id the reader can return is an id the registry accepts."""
from __future__ import annotations

import re

MAX_BADGE_CHARS = 64
# A plain badge id: letters, digits and . _ : - (1 to 64 characters, starting with a letter or digit).
PLAIN_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9._:-]{0,%d}" % (MAX_BADGE_CHARS - 1))
RULE = f"letters, digits and . _ : - only, starting with a letter or digit, at most {MAX_BADGE_CHARS} characters"


def badge_problem(badge_id: str) -> str | None:
    """Why a registry's badge id can never be read from a badge (None when it can)."""
    if PLAIN_ID.fullmatch(badge_id):
        return None
    return f"{badge_id[:80]!r} can never be read from a badge ({RULE})"
