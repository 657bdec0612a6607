"""The console's guard (an ASGI middleware): Host check on loopback, the per-run token on other addresses, CSRF on every POST."""
from __future__ import annotations

import hmac
import ipaddress
import os
import secrets
from http.cookies import SimpleCookie
from pathlib import Path
from urllib.parse import parse_qs, urlencode

from starlette.responses import PlainTextResponse, RedirectResponse

CSRF_HEADER = "x-csrf-token"
SAFE_METHODS = ("GET", "HEAD")


def is_loopback(host: str) -> bool:
    """Whether a bind address reaches this machine only (127.0.0.0/8, ::1, localhost)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def write_token(path: Path, token: str) -> None:
    """Store the token owner-only (0600), replacing an older file of a previous run."""
    path.unlink(missing_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w", encoding="ascii") as f:
        f.write(token + "\n")


class Guard:
    """Wraps the console's app: refuses what a browser on another site, another machine without the token, or a rebound DNS name sends."""

    def __init__(self, app, *, port: int, bind_host: str, token: str | None, csrf: str) -> None:
        self.app, self.token, self.csrf = app, token, csrf
        self.cookie = f"seagr_console_{port}"  # cookies ignore ports: one name per console
        self.allowed_hosts: set[str] | None = None  # Host headers accepted; None: any (the token guards)
        if is_loopback(bind_host):
            names = {"127.0.0.1", "localhost", "[::1]", f"[{bind_host}]" if ":" in bind_host else bind_host}
            self.allowed_hosts = {f"{n}:{port}" for n in names}

    async def __call__(self, scope, receive, send) -> None:
        """Check one request, then pass it on or answer 400/401/403."""
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope["headers"]}
        host = headers.get("host", "")
        if self.allowed_hosts is not None and host not in self.allowed_hosts:
            await PlainTextResponse(f"refused: Host {host!r} is not this console's address (DNS rebinding?)",
                                    403)(scope, receive, send)
            return
        if self.token is not None:
            query = parse_qs(scope.get("query_string", b"").decode("latin-1"))
            given = query.get("token", [None])[0]
            if given is not None and same(given, self.token) and scope["method"] in SAFE_METHODS:
                rest = urlencode({k: v for k, v in query.items() if k != "token"}, doseq=True)
                response = RedirectResponse(scope["path"] + (f"?{rest}" if rest else ""), 303)
                response.set_cookie(self.cookie, self.token, httponly=True, samesite="strict", path="/")
                await response(scope, receive, send)
                return
            if not self._has_token(headers):
                await PlainTextResponse("token required: open the address with ?token=... that seagr-host printed "
                                        "at start (also in its owner-only token file)", 401,
                                        headers={"WWW-Authenticate": "Bearer"})(scope, receive, send)
                return
        if scope["method"] not in SAFE_METHODS:
            problem = self._csrf_problem(headers, host)
            if problem:
                await PlainTextResponse(f"refused: {problem}", 403)(scope, receive, send)
                return
        await self.app(scope, receive, send)

    def _has_token(self, headers: dict[str, str]) -> bool:
        """The token in the console's cookie or an Authorization: Bearer header."""
        assert self.token is not None
        auth = headers.get("authorization", "")
        if auth.lower().startswith("bearer ") and same(auth[7:].strip(), self.token):
            return True
        jar = SimpleCookie()
        try:
            jar.load(headers.get("cookie", ""))
        except Exception:  # a malformed Cookie header is no token
            return False
        morsel = jar.get(self.cookie)
        return morsel is not None and same(morsel.value, self.token)

    def _csrf_problem(self, headers: dict[str, str], host: str) -> str | None:
        """Why a state-changing request is refused (another site's page, no CSRF token), or None."""
        origin = headers.get("origin")
        if origin is not None and origin not in (f"http://{host}", f"https://{host}"):
            return f"cross-site request from {origin}"
        site = headers.get("sec-fetch-site")
        if site is not None and site not in ("same-origin", "none"):
            return f"cross-site request (Sec-Fetch-Site {site})"
        if not same(headers.get(CSRF_HEADER, ""), self.csrf):
            return "missing or wrong CSRF token (reload the console page)"
        return None


def same(given: str, secret: str) -> bool:
    """Whether a secret given by a client is ours, in constant time (any characters: a non-ASCII one is simply wrong)."""
    return hmac.compare_digest(given.encode("utf-8", "surrogateescape"), secret.encode("utf-8"))


def new_secret() -> str:
    """A fresh random secret for one run (token or CSRF)."""
    return secrets.token_urlsafe(24)
