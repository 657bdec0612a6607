"""The console's venue page (run --console with --mqtt): every robot of the venue from their retained statuses."""
from __future__ import annotations

import json
import threading
from pathlib import Path
from typing import Any

from starlette.requests import Request
from starlette.responses import Response
from starlette.routing import BaseRoute, Route

from .app import NO_STORE, Page

STATIC = Path(__file__).resolve().parent / "static"


class VenueSource:
    """A VenueWatcher made on first use (never at start: a broker that is away must not hold up greeting)."""

    def __init__(self, cfg: Any) -> None:
        self.cfg = cfg
        self._watcher: Any = None
        self._lock = threading.Lock()

    def view(self) -> dict[str, Any]:
        """The venue view as data, or {"error": why} while the broker cannot be reached."""
        from ..venue import VenueError, VenueWatcher, venue_view
        with self._lock:
            if self._watcher is None:
                try:
                    self._watcher = VenueWatcher(self.cfg)
                except VenueError as exc:
                    return {"venue": self.cfg.venue, "broker": self.cfg.url, "robots": [], "error": str(exc)}
            return venue_view(self._watcher)

    def open(self, session: Any) -> None:
        """A session hook: nothing to do at open (the watcher is made on first use)."""

    def close(self, session: Any = None) -> None:
        """A session hook: disconnect the watcher, if one was made."""
        with self._lock:
            if self._watcher is not None:
                self._watcher.close()
                self._watcher = None


def venue_page(cfg: Any) -> tuple[Page, VenueSource]:
    """The page and its data source, for a console whose run publishes to venue cfg."""
    source = VenueSource(cfg)

    def routes(console: Any) -> list[BaseRoute]:
        """GET /api/venue: the view as JSON (made in a worker thread: it may wait for the broker)."""
        async def venue(request: Request) -> Response:
            """The venue view now."""
            from starlette.concurrency import run_in_threadpool
            view = await run_in_threadpool(source.view)
            return Response(json.dumps(view), media_type="application/json", headers=NO_STORE)
        return [Route("/api/venue", venue, methods=["GET"])]

    return Page("Venue", "/venue", STATIC / "venue.html", routes), source


def add_venue_page(hooks: list[Any], cfg: Any) -> list[Any]:
    """Give every console among the session's hooks the venue page; the hooks to add (the page's source, closed at the end)."""
    from .server import Console
    consoles = [h for h in hooks if isinstance(h, Console)]
    if not consoles:
        return []
    page, source = venue_page(cfg)
    for console in consoles:
        console.pages.append(page)
    return [source]
