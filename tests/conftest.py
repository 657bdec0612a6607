"""Shared pytest set-up: the sanitized suite runs only in its own process (see test_sanitized.py)."""
import os

collect_ignore = [] if os.environ.get("SEAGR_SANITIZED") == "1" else ["sanitized"]
