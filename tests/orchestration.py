"""An Orchestrator on an asyncio loop of its own against a real link (a pty peer or seagr-fwsim), for the tests: the session's loop without the rest of a session."""
from __future__ import annotations

import asyncio
import time
from typing import Any, Awaitable, Callable

from seagr.board.link import Link
from seagr.session.orchestrator import Orchestrator

LOOK_S = 0.01


def run_orchestrator(port: str, make: Callable[[Link], Orchestrator], *, until_left: int | None = None,
                     until: Callable[[Orchestrator], bool] | None = None, idle_after_s: float = 0.0,
                     before: Callable[[Link, Orchestrator], Awaitable[Any]] | None = None,
                     after: Callable[[Link, Orchestrator], Awaitable[Any]] | None = None,
                     timeout_s: float = 30.0, link_class: type[Link] = Link,
                     keep_bus: bool = False) -> tuple[Orchestrator, Any]:
    """Open the link with the orchestrator on it; run before(link, orch); wait until until_left visitors have left
    and/or until(orch) holds (each first, the positive event), then idle_after_s; run after(link, orch); stop and close.
    Returns (the orchestrator, after's result). TimeoutError when the awaited event does not come in timeout_s.
    link_class: a Link of the test's own (one whose GREET fails, say); keep_bus: the bus stays open (the test's own,
    published to afterwards), else it is closed with the rest."""
    async def body() -> tuple[Orchestrator, Any]:
        """All on this loop."""
        link = link_class(port, reconnect=False)
        orch = make(link)
        link.on_event = orch.handle
        orch.start()
        result = None
        try:
            await link.open()
            if before is not None:
                await before(link, orch)
            deadline = time.monotonic() + timeout_s
            while not ((until_left is None or orch.visits_left >= until_left) and (until is None or until(orch))):
                if time.monotonic() >= deadline:
                    raise TimeoutError(f"the awaited event did not come in {timeout_s:.0f} s "
                                       f"({orch.visits_left} visitor(s) left)")
                await asyncio.sleep(LOOK_S)
            if idle_after_s:
                await asyncio.sleep(idle_after_s)
            if after is not None:
                result = await after(link, orch)
        finally:
            await orch.stop()
            await link.close()
            if keep_bus:
                orch.bus.flush(10.0)
            else:
                orch.bus.close()
        return orch, result
    return asyncio.run(body())


def greet_once(port: str, make: Callable[[Link], Orchestrator]) -> Any:
    """Open a link to port, run greet_visitor once (zone entered now); its decision."""
    async def greet(link: Link, orch: Orchestrator) -> Any:
        """One visitor, now."""
        return await orch.greet_visitor(time.monotonic() * 1000.0)
    return run_orchestrator(port, make, after=greet)[1]
