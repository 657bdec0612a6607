"""What an operator can ask of a session (STOP, RESUME, its state, quit), carried out on the session's loop; the STOP latch sent again after a reset."""
from __future__ import annotations

import asyncio
import threading
from typing import Callable

from .. import _protocol as P
from .. import records as R
from ..board.link import Link, LinkError, NackError

COMMANDS = ("stop", "resume", "status", "port", "threads", "quit")
LINK_WAIT_S = 60.0  # a request (a venue command) that comes before the board's link is up waits this long for it
LINK_LOOK_S = 0.05  # how often a waiting request looks whether the link is up
ESTOP_LATCH = ("local", "e-stop")  # the latch an e-stop leaves on the board (resume_needed), held here like a local STOP
ESTOP_SEEN = P.StatusFlag.ESTOP_OPEN | P.StatusFlag.RESUME_NEEDED
SENT = {"stop": "STOP sent", "resume": "RESUME sent"}  # the operator's echo of a command the board then confirms
ESTOP_HOLDS = ("the e-stop loop on D7 is open: the robot stays stopped (every joint holds). Close the loop (twist the "
               "button out), then resume again")


class Operator:
    """The operator's commands on the session's loop: do() there, request() from any other thread."""

    def __init__(self, link: Link, on_quit: Callable[[], None], echo: Callable[[str], None] = print) -> None:
        self.link, self.on_quit, self.echo = link, on_quit, echo
        self.latch: tuple[str, str] | None = None  # the STOP asked for: (origin "local" or "venue", who); sent again after a reset
        self.loop: asyncio.AbstractEventLoop | None = None  # the session's loop, once it runs (start())
        self._early: list[tuple[str, str, str, Callable[[str], None] | None, float]] = []  # requests before it ran
        self._lock = threading.Lock()  # between request() from other threads and start()
        self._latching = asyncio.Lock()  # RESUME and the STOP sent again after a reset, one at a time (a STOP takes no
        # turn here: it sets the latch at once, and a RESUME in progress leaves a latch set meanwhile standing)

    async def do(self, command: str, source: str, origin: str = "local") -> str:
        """Run one operator command on the loop; its answer as one line ("ok: ..." or "error: ...").

        origin "venue": a venue command (a venue RESUME does not clear a STOP latched here)."""
        try:
            if command == "stop":
                keep = self.latch is not None and self.latch[0] == "local"  # a local STOP stays local: a venue
                self.latch = ("local", self.latch[1]) if keep else (origin, source)  # RESUME must not clear it; a new
                # latch each time, at once: a RESUME still in progress then leaves it standing
                await self.link.command(P.Stop())  # never behind the lock: STOP goes first on the link too
                answer = ("ok: STOP latched: nothing moves (every joint holds, no gesture, no step-back) until resume "
                          "(r, or seagr-host resume)")
            elif command == "resume":
                async with self._latching:
                    latch = self.latch
                    if origin == "venue" and latch is not None and latch[0] == "local":
                        answer = (f"error: STOP was latched here ({latch[1]}): a venue RESUME does not clear it; "
                                  "resume at the robot")
                        self.echo(f"{source}: {answer[7:]}")
                        return answer
                    try:
                        await self.link.command(P.Resume())
                    except NackError as exc:  # refused while the e-stop loop is open: say that, not the code
                        if exc.reason == P.NackReason.STOPPED and (await self.link.status()).flags & P.StatusFlag.ESTOP_OPEN:
                            answer = "error: " + ESTOP_HOLDS
                            self.echo(f"{source}: {answer[7:]}")
                            return answer
                        raise
                    if self.latch is latch:  # a STOP asked meanwhile stands
                        self.latch = None
                answer = "ok: resumed: the robot greets again"  # an e-stop opened since is the board's own event
            elif command == "status":
                st = await self.link.status()
                latched = "STOP latched" if st.flags & P.StatusFlag.LATCHED else "running"
                estop = ", e-stop loop open" if st.flags & P.StatusFlag.ESTOP_OPEN else ""
                if st.flags & P.StatusFlag.RESUME_NEEDED:
                    estop += ", stopped after the e-stop until resume"
                if st.flags & P.StatusFlag.ESTOP_WIRING:
                    estop += ", e-stop wiring fault (check the loop's wires)"
                return f"ok: {latched}{estop}, gate {P.GateState(st.gate_state).name.lower()}, distance {st.distance_mm} mm"
            elif command == "port":
                return f"ok: {self.link.port}"
            elif command == "threads":
                names = sorted(t.name for t in threading.enumerate())
                return f"ok: {len(names)} thread(s): {', '.join(names)}"
            elif command == "quit":
                self.on_quit()
                answer = "ok: quitting"
            else:
                return f"error: unknown command {command!r} (one of {', '.join(COMMANDS)})"
        except NackError as exc:
            return f"error: {exc}"
        except LinkError as exc:
            if command == "stop":
                self.echo(f"{source}: STOP not sent (link: {exc}): it is sent as soon as the board is back")
            return f"error: link: {exc}"
        except Exception as exc:  # a bug must not end what reads the keys or the socket
            self.echo(f"{source}: {command} failed: {type(exc).__name__}: {exc}")
            return f"error: {type(exc).__name__}: {exc}"
        self.echo(f"{source}: {SENT.get(command, answer[4:])}")  # what the board then does is its event's own line
        return answer

    def request(self, command: str, source: str, origin: str = "local", done: Callable[[str], None] | None = None,
                wait_link_s: float = LINK_WAIT_S) -> None:
        """From any thread, without blocking: the loop carries command out once the link is up (waiting up to
        wait_link_s), as do() would; done(answer) is then called on the loop (it must only hand the answer on)."""
        with self._lock:
            loop = self.loop
            if loop is None:  # the session has not started yet: carried out once it does
                self._early.append((command, source, origin, done, wait_link_s))
                return
        try:
            loop.call_soon_threadsafe(lambda: loop.create_task(self._requested(command, source, origin, done,
                                                                               wait_link_s)))
        except RuntimeError:  # the loop has closed: the session has ended
            if done is not None:
                done("error: the session is not running")

    def start(self, loop: asyncio.AbstractEventLoop) -> None:
        """The session's loop runs (called on it): requests handed in before are carried out now."""
        with self._lock:
            self.loop = loop
            early, self._early = self._early, []
        for command, source, origin, done, wait_link_s in early:
            loop.create_task(self._requested(command, source, origin, done, wait_link_s))

    async def _requested(self, command: str, source: str, origin: str, done: Callable[[str], None] | None,
                         wait_link_s: float) -> None:
        """A request on the loop: wait for the link (a timer, not a thread), do it, answer."""
        waited = 0.0
        try:
            while not self.link.up and waited < wait_link_s:
                await asyncio.sleep(LINK_LOOK_S)
                waited += LINK_LOOK_S
            answer = (await self.do(command, source, origin) if self.link.up
                      else f"error: the board's link is not up (waited {wait_link_s:.0f} s)")
        except asyncio.CancelledError:  # the session ended first: the requester still hears of it
            if done is not None:
                done("error: the session ended before the command was carried out")
            raise
        if done is not None:
            try:
                done(answer)
            except Exception as exc:  # the requester's callback failing is said, never lost
                self.echo(f"{source}: answering {command} failed: {type(exc).__name__}: {exc}")

    def seen(self, record: R.Record) -> None:
        """The board showed its e-stop (EVENT estop_open / estop_released, STATUS flag estop_open / resume_needed):
        a reset forgets that latch, so it is held here like a local STOP and sent again until a RESUME clears it."""
        if self.latch is None and (
                (isinstance(record, R.BoardEvent) and record.event in ("estop_open", "estop_released")) or
                (isinstance(record, R.StatusSample) and record.flags & ESTOP_SEEN)):
            self.latch = ESTOP_LATCH

    async def link_back(self, state: str) -> None:
        """The link came up again or the board reset (which forgets STOP): send the latched STOP again and say so."""
        why = "the board reset" if state == "reset" else "the link is back"
        async with self._latching:
            latch = self.latch  # read with the lock held: a RESUME in progress has finished, or not begun
            if latch is None:
                return
            try:
                await self.link.command(P.Stop())
            except (LinkError, NackError) as exc:
                self.echo(f"{why}: STOP ({latch[1]}) could not be sent again: {exc}")
                return
        self.echo(f"{why} and had forgotten STOP: sent it again ({latch[1]}); resume to clear it")
