"""The console's venue page (run --console with --mqtt): every robot of the venue from their retained statuses, as the
robot's own venue bridge receives them (no second broker client in run)."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from starlette.requests import Request
from starlette.responses import Response
from starlette.routing import BaseRoute, Route

from .app import NO_STORE, Page

STATIC = Path(__file__).resolve().parent / "static"


def venue_page(bridge: Any) -> Page:
    """The page for a console whose run has the venue bridge bridge (a VenueBridge, asked to keep every robot's status)."""
    bridge.watch_venue()

    def routes(console: Any) -> list[BaseRoute]:
        """GET /api/venue: the view as JSON (from the bridge's memory: it never waits for the broker)."""
        async def venue(request: Request) -> Response:
            """The venue view now (with "error" while the broker cannot be reached)."""
            return Response(json.dumps(bridge.venue_view()), media_type="application/json", headers=NO_STORE)
        return [Route("/api/venue", venue, methods=["GET"])]

    return Page("Venue", "/venue", STATIC / "venue.html", routes)


def add_venue_page(hooks: list[Any], bridge: Any) -> list[Any]:
    """Give every console among the session's hooks the venue page of bridge; the hooks to add (none: the bridge is
    the run's and closes with it)."""
    from .server import Console
    consoles = [h for h in hooks if isinstance(h, Console)]
    if not consoles:
        return []
    page = venue_page(bridge)
    for console in consoles:
        console.pages.append(page)
    return []
