"""The console's Starlette app: its pages (a list other features extend), the live event stream (SSE), the preview (MJPEG), STOP/RESUME and calibration."""
from __future__ import annotations

import asyncio
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

from starlette.applications import Starlette
from starlette.requests import Request
from starlette.responses import HTMLResponse, JSONResponse, Response, StreamingResponse
from starlette.routing import BaseRoute, Route

from .calibration import CalibrationError
from .state import LED_LEGEND

if TYPE_CHECKING:
    from . import Console

STATIC = Path(__file__).parent / "static"
NO_STORE = {"Cache-Control": "no-store"}  # nothing the console serves is kept by the browser (no image on disk)
EVENT_POLL_S = 0.1  # how often an event stream looks for a new state
BEAT_S = 0.5  # with no new state, a "beat" event this often: the page tells a silent host from a quiet one (live.js)
RETRY_MS = 1000  # how soon a browser reconnects a broken event stream
BOUNDARY = "seagr_frame"  # between the JPEGs of the MJPEG preview
ASSET_TYPES = {".js": "text/javascript; charset=utf-8", ".css": "text/css; charset=utf-8", ".html": "text/html; charset=utf-8",
               ".png": "image/png", ".svg": "image/svg+xml"}


@dataclass
class Page:
    """One page of the console: its link in the navigation, its HTML file and the API routes it needs."""

    name: str
    path: str
    html: Path
    routes: Callable[["Console"], list[BaseRoute]] = field(default=lambda console: [])


# The end of every page's header ({{controls}}): the navigation, STOP and RESUME (console.js binds them), the answer line.
CONTROLS = """<nav>{{nav}}</nav>
  <div class="controls">
    <button id="stop" class="stop">STOP</button>
    <button id="resume" class="resume">RESUME</button>
  </div>
</header>
<p id="answer" class="answer" role="status"></p>"""


def page_html(console: "Console", page: Page) -> str:
    """A page's HTML with the run's CSRF token and the navigation filled in (made once, when the app is)."""
    here = ' class="here"'
    nav = " ".join(f'<a href="{p.path}"{here if p is page else ""}>{p.name}</a>' for p in console.pages)
    return (page.html.read_text(encoding="utf-8").replace("{{controls}}", CONTROLS).replace("{{csrf}}", console.csrf)
            .replace("{{nav}}", nav))


def page_route(html: str) -> Callable[[Request], Any]:
    """The endpoint serving one page's HTML (async: it runs on the session's loop, no worker thread)."""
    async def page(request: Request) -> Response:
        """The page."""
        return HTMLResponse(html, headers={**NO_STORE, "Content-Security-Policy": "default-src 'self'; img-src 'self' blob:",
                                           "X-Frame-Options": "DENY", "Referrer-Policy": "no-referrer"})
    return page


def static_route(folder: Path) -> Callable[[Request], Any]:
    """The endpoint of /static/NAME: the folder's assets read once into memory and served from there (no file
    reads, so no worker threads, while the session runs); an unknown name is a 404."""
    assets = {f.name: (f.read_bytes(), ASSET_TYPES.get(f.suffix, "application/octet-stream"))
              for f in sorted(folder.iterdir()) if f.is_file() and f.suffix in ASSET_TYPES}

    async def asset(request: Request) -> Response:
        """One asset."""
        found = assets.get(request.path_params["name"])
        if found is None:
            return Response("not found", 404, headers=NO_STORE)
        return Response(found[0], media_type=found[1], headers=NO_STORE)
    return asset


async def _body(request: Request) -> dict[str, Any]:
    """A POST's JSON object body ({} when empty)."""
    raw = await request.body()
    if not raw:
        return {}
    try:
        data = json.loads(raw)
    except (ValueError, RecursionError):  # not JSON, an integer of thousands of digits, nesting too deep
        data = None
    if not isinstance(data, dict):
        raise CalibrationError("the request body must be a JSON object")
    return data


def live_routes(console: "Console") -> list[BaseRoute]:
    """The live page's API: state, the event stream, the preview, STOP and RESUME."""
    async def state(request: Request) -> Response:
        """The state now, as JSON."""
        return Response(console.state.json(), media_type="application/json", headers=NO_STORE)

    async def events(request: Request) -> Response:
        """Server-sent events: the state each time it changes, else a beat every BEAT_S (silence means a host gone)."""
        async def stream():
            """One browser's stream, ended by the console's close or the browser going away."""
            sent, last = -1, 0.0
            yield f"retry: {RETRY_MS}\n\n"
            while not console.closing:
                now = time.monotonic()
                if console.state.version != sent:
                    sent = console.state.version
                    console.events_sent += 1
                    yield f"event: state\ndata: {console.state.json()}\n\n"
                    last = now
                elif now - last >= BEAT_S:
                    yield f"event: beat\ndata: {sent}\n\n"
                    last = now
                await asyncio.sleep(EVENT_POLL_S)
        return StreamingResponse(stream(), media_type="text/event-stream", headers={**NO_STORE, "X-Accel-Buffering": "no"})

    async def preview(request: Request) -> Response:
        """The preview as MJPEG (multipart/x-mixed-replace): encoded only while this (or another) browser watches."""
        tap = console.tap
        if tap is None:
            return Response("preview off (the operator turned it off, or this session has no camera)", 404,
                            headers=NO_STORE)

        async def stream():
            """Send each new JPEG until the browser goes away."""
            tap.attach()
            console.viewers += 1
            try:
                seq = 0
                while not console.closing:
                    seq, jpeg = await tap.next_jpeg(seq, 0.5)
                    if jpeg is not None:
                        console.images_sent += 1
                        yield (b"--" + BOUNDARY.encode() + b"\r\nContent-Type: image/jpeg\r\nContent-Length: " + str(len(jpeg)).encode()
                               + b"\r\n\r\n" + jpeg + b"\r\n")
            finally:
                console.viewers -= 1
                tap.detach()
        return StreamingResponse(stream(), media_type=f"multipart/x-mixed-replace; boundary={BOUNDARY}", headers=NO_STORE)

    async def snapshot_jpeg(request: Request) -> Response:
        """One preview picture (the newest), for a page that polls or a check."""
        tap = console.tap
        if tap is None:
            return Response("preview off", 404, headers=NO_STORE)
        tap.attach()
        try:
            _, jpeg = await tap.next_jpeg(0, 3.0)
        finally:
            tap.detach()
        if jpeg is None:
            return Response("no image yet", 503, headers=NO_STORE)
        return Response(jpeg, media_type="image/jpeg", headers=NO_STORE)

    async def operator(request: Request) -> Response:
        """STOP or RESUME through the session's operator (the same path as the keys and seagr-host stop)."""
        command = request.path_params["command"]
        if command not in ("stop", "resume"):
            return JSONResponse({"ok": False, "answer": f"error: {command!r}: only stop and resume"}, status_code=404)
        answer = await console.operator.do(command, "console")  # on the session's loop, as the keys' and the socket's
        return JSONResponse({"ok": answer.startswith("ok"), "answer": answer}, status_code=200 if answer.startswith("ok") else 409,
                            headers=NO_STORE)

    async def legend(request: Request) -> Response:
        """The status LED's legend and what the preview shows."""
        return JSONResponse({"led": LED_LEGEND, "preview": console.preview_mode}, headers=NO_STORE)

    return [Route("/api/state", state), Route("/api/events", events), Route("/api/legend", legend),
            Route("/preview.mjpg", preview), Route("/preview.jpg", snapshot_jpeg),
            Route("/api/operator/{command:str}", operator, methods=["POST"])]


def calibration_routes(console: "Console") -> list[BaseRoute]:
    """The calibration page's API: joints and gate, jog, store, done, gate distances, save."""

    async def call(action: Callable[..., Any], *args: Any) -> Response:
        """Run one calibration action (on the session's loop, which owns the link); a refusal is a 409 with its sentence."""
        try:
            result = await action(*args)
        except CalibrationError as exc:
            return JSONResponse({"ok": False, "error": str(exc)}, status_code=409, headers=NO_STORE)
        if isinstance(result, dict) and {"d_min_mm", "d_max_mm"} <= set(result):
            console.state.set_gate_limits(result["d_min_mm"], result["d_max_mm"])
        return JSONResponse({"ok": True, "result": result}, headers=NO_STORE)

    async def config(request: Request) -> Response:
        """Every joint and the gate distances."""
        async def both() -> dict[str, Any]:
            """Joints, then the gate."""
            return {"joints": await console.calibration.joints(), "gate": await console.calibration.gate()}
        return await call(both)

    async def post(request: Request) -> Response:
        """One calibration action named in the path, its arguments in the JSON body."""
        try:
            body = await _body(request)
            what = request.path_params["action"]
            c = console.calibration
            if what == "jog":
                target, step = body.get("us"), body.get("step_us")
                for v in (target, step):
                    if v is not None and (isinstance(v, bool) or not isinstance(v, int)):
                        raise CalibrationError(f"{v!r} is not a whole number of us")
                return await call(c.jog, str(body.get("servo", "")), target, step)
            if what == "store":
                return await call(c.store, str(body.get("servo", "")), str(body.get("what", "")))
            if what == "done":
                return await call(c.done, str(body.get("servo", "")))
            if what == "gate":
                return await call(c.set_gate, {k: v for k, v in body.items() if k in ("d_min_mm", "d_max_mm")} or body)
            if what == "save":
                return await call(c.save)
        except CalibrationError as exc:
            return JSONResponse({"ok": False, "error": str(exc)}, status_code=400, headers=NO_STORE)
        return JSONResponse({"ok": False, "error": f"unknown action {what!r}"}, status_code=404, headers=NO_STORE)

    return [Route("/api/calibration", config), Route("/api/calibration/{action:str}", post, methods=["POST"])]


EXTRA_PAGES: list[Page] = []  # pages other features register (register_page) for every console from then on


def register_page(page: Page) -> None:
    """Add a page (the venue's, say) to every console opened from now on; its routes(console) get the console."""
    if all(p.path != page.path for p in EXTRA_PAGES):
        EXTRA_PAGES.append(page)


def default_pages() -> list[Page]:
    """The console's own pages (live and calibration), then the registered ones."""
    return [Page("Live", "/", STATIC / "index.html", live_routes),
            Page("Calibration", "/calibrate", STATIC / "calibrate.html", calibration_routes), *EXTRA_PAGES]


def make_app(console: "Console") -> Starlette:
    """The app of one console: every page's HTML route and API routes, and the static assets (served here, no CDN)."""
    routes: list[BaseRoute] = []
    for page in console.pages:
        routes.append(Route(page.path, page_route(page_html(console, page))))
        routes += page.routes(console)
    routes.append(Route("/static/{name:str}", static_route(STATIC)))
    return Starlette(routes=routes)
