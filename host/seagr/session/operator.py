"""What an operator can ask of a session: STOP, RESUME, its state, quit; the STOP latch sent again after a reset."""
from __future__ import annotations

import threading
from typing import Callable

from .. import _protocol as P
from ..board.link import Link, LinkError, NackError

COMMANDS = ("stop", "resume", "status", "port", "quit")
LINK_WAIT_S = 60.0  # a request (a venue command) that comes before the board's link is up waits this long for it


class Operator:
    """What an operator can ask of a session: STOP, RESUME, its state, quit."""

    def __init__(self, link: Link, quit_event: threading.Event, echo: Callable[[str], None] = print) -> None:
        self.link, self.quit_event, self.echo = link, quit_event, echo
        self.latch: tuple[str, str] | None = None  # the STOP asked for: (origin "local" or "venue", who); sent again after a reset
        self._lock = threading.Lock()

    def do(self, command: str, source: str, origin: str = "local") -> str:
        """Run one operator command; its answer as one line ("ok: ..." or "error: ..."). origin "venue": a venue command."""
        try:
            if command == "stop":
                with self._lock:
                    if self.latch is None or self.latch[0] != "local":
                        self.latch = (origin, source)  # a local STOP stays local: a venue RESUME must not clear it
                self.link.command(P.Stop())
                answer = "ok: STOP latched: the robot stays still (step-back still works) until resume"
            elif command == "resume":
                with self._lock:
                    latch = self.latch
                if origin == "venue" and latch is not None and latch[0] == "local":
                    answer = f"error: STOP was latched here ({latch[1]}): a venue RESUME does not clear it; resume at the robot"
                    self.echo(f"{source}: {answer[7:]}")
                    return answer
                self.link.command(P.Resume())
                with self._lock:
                    self.latch = None
                answer = "ok: resumed: the robot greets again"
                if self.link.status().flags & P.StatusFlag.ESTOP_OPEN:
                    answer = ("ok: STOP cleared, but the e-stop loop on D7 is open: the robot stays stopped until "
                              "the loop is closed")
            elif command == "status":
                st = self.link.status()
                latched = "STOP latched" if st.flags & P.StatusFlag.LATCHED else "running"
                estop = ", e-stop loop open" if st.flags & P.StatusFlag.ESTOP_OPEN else ""
                return f"ok: {latched}{estop}, gate {P.GateState(st.gate_state).name.lower()}, distance {st.distance_mm} mm"
            elif command == "port":
                return f"ok: {self.link.port}"
            elif command == "quit":
                self.quit_event.set()
                answer = "ok: quitting"
            else:
                return f"error: unknown command {command!r} (one of {', '.join(COMMANDS)})"
        except NackError as exc:
            return f"error: {exc}"
        except LinkError as exc:
            if command == "stop":
                self.echo(f"{source}: STOP not sent (link: {exc}): it is sent as soon as the board is back")
            return f"error: link: {exc}"
        except Exception as exc:  # a bug must not end the thread that reads keys or the socket
            self.echo(f"{source}: {command} failed: {type(exc).__name__}: {exc}")
            return f"error: {type(exc).__name__}: {exc}"
        self.echo(f"{source}: {answer[4:]}")
        return answer

    def request(self, command: str, source: str, origin: str = "local", done: Callable[[str], None] | None = None,
                wait_link_s: float = LINK_WAIT_S) -> None:
        """Carry out command without blocking the caller (any thread): once the link is up (waiting up to wait_link_s),
        as do() would; done(answer) is then called (it must only hand the answer on, never block)."""
        def work() -> None:
            """Wait for the link, run the command, hand the answer over."""
            import time
            t0 = time.monotonic()
            while not self.link.up and time.monotonic() - t0 < wait_link_s and not self.quit_event.is_set():
                time.sleep(0.05)
            answer = (self.do(command, source, origin) if self.link.up
                      else f"error: the board's link is not up (waited {wait_link_s:.0f} s)")
            if done is not None:
                done(answer)
        threading.Thread(target=work, name="seagr-operator-request", daemon=True).start()

    def link_back(self, state: str) -> None:
        """The link came up again or the board reset (which forgets STOP): send the latched STOP again and say so."""
        with self._lock:
            latch = self.latch
        if latch is None:
            return
        why = "the board reset" if state == "reset" else "the link is back"
        try:
            self.link.command(P.Stop())
        except (LinkError, NackError) as exc:
            self.echo(f"{why}: STOP ({latch[1]}) could not be sent again: {exc}")
            return
        self.echo(f"{why} and had forgotten STOP: sent it again ({latch[1]}); resume to clear it")
