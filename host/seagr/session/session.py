"""One greeting session for run and demo, started and stopped in one order: link, operator controls (keys, control socket), orchestrator; an orderly exit sends STOP unless standalone."""
from __future__ import annotations

import contextlib
import gc
import signal
import threading
from typing import Any, Callable, Iterator, Sequence

from .. import _protocol as P
from .. import records as R
from ..board.link import Link, LinkError
from ..records import RecordBus
from ..records.log import InteractionLog
from .camera import LatestFrame
from .control import ControlError, ControlServer
from .inputs import Inputs
from .keys import KEY_HELP, KeyReader
from .operator import Operator
from .orchestrator import Orchestrator, Summary
from .perceiver import Perception

ON_EXIT = ("stop", "standalone")
EXIT_TEXT = {
    "stop": "STOP sent before closing: the board stays still (LED blinking 2 Hz) until seagr-host resume "
            "or the next port open, which resets an Uno",
    "standalone": "left standalone: the board greets on its own (its offline fallback) once it misses the host",
}


class Session:
    """The parts of one greeting session; open(), run(), close() in that order (close is safe after a failed open)."""

    def __init__(self, name: str, link: Link, inputs: Inputs, log: InteractionLog, *, frames: LatestFrame | None = None,
                 perception: Perception | None = None, speaker: Any = None, on_exit: str = "stop",
                 keys: bool = True, control: bool = True, echo: Callable[[str], None] = print,
                 hooks: Sequence[Any] = (), venue: Any = None) -> None:
        if on_exit not in ON_EXIT:
            raise ValueError(f"on_exit {on_exit!r} is not one of {', '.join(ON_EXIT)}")
        self.name, self.link, self.inputs, self.log = name, link, inputs, log
        self.frames, self.perception, self.speaker = frames, perception, speaker
        self.on_exit, self.echo = on_exit, echo
        self.stop = threading.Event()
        self.interrupted = False  # a second Ctrl-C ended the session at once
        self.stopped_early = False  # the operator (or a signal) ended the session, not its own end
        self.operator = Operator(link, self.stop, self._tell)
        if log.warn is not None:
            log.report_to(self._log_trouble, as_records=True)  # a record while the session is open: the console and the venue see it too
        self.bus = RecordBus()  # the session's record stream: the orchestrator publishes, every sink subscribes
        self.bus.subscribe("operator-latch", self._link_back)
        self.venue = venue  # a VenueBridge (seagr-host run --mqtt): subscribes to the bus at open, obeys a venue STOP/RESUME
        self.orchestrator: Orchestrator | None = None
        self._want_keys, self._want_control = keys, control
        self._keys: KeyReader | None = None
        self._control: ControlServer | None = None
        self._opened = False
        self._loop_done = False  # close() has taken the last notices: from then on they are said on the terminal only
        self._notice_lock = threading.Lock()
        self.hooks = list(hooks)  # add-ons (the operator console): hook.open(session) after the link, hook.close(session) first

    def open(self) -> P.Hello:
        """Open the link (waiting for HELLO), then start listening to the operator."""
        hello = self.link.open()
        self._opened = True
        self.orchestrator = Orchestrator(self.link, self.frames, self.inputs.registry, self.inputs.catalogue,
                                         self.perception, self.log, self.inputs.settings, speaker=self.speaker,
                                         echo=self.echo, bus=self.bus, venue=self.venue)
        if self.venue is not None:
            self.venue.attach(self.bus, self.operator, self.orchestrator.summary.fold)
        if self._want_control:
            try:
                self._control = ControlServer(self.link.port, self.operator)
            except (ControlError, OSError) as exc:
                self.echo(f"{self.name}: no control socket, seagr-host stop cannot reach this session: {exc}")
        if self._want_keys and KeyReader.usable():
            self._keys = KeyReader(self.operator)
            self.echo(f"{self.name}: {KEY_HELP}")
        for hook in self.hooks:
            hook.open(self)
        return hello

    def run(self, until_visits: int | None = None, idle_after_s: float = 0.0) -> Summary:
        """Greet until stop (Ctrl-C, SIGTERM, the quit key, seagr-host quit) or until_visits visitors have left."""
        assert self.orchestrator is not None, "open() first"
        with self._signals():
            try:
                summary = self.orchestrator.run(self.stop, until_visits=until_visits, idle_after_s=idle_after_s)
            except KeyboardInterrupt:
                self.interrupted = True
                summary = self.orchestrator.summary
        self.stopped_early = self.stop.is_set()
        return summary

    def _link_back(self, record: R.Record) -> None:
        """A board that reset or came back has forgotten STOP: the operator sends a latched one again."""
        if isinstance(record, R.LinkChange) and record.state in ("up", "reset"):
            self.operator.link_back(record.state)

    def _tell(self, text: str) -> None:
        """What the operator did."""
        self._notice("operator", text)

    def _log_trouble(self, text: str) -> None:
        """A log target that cannot be written, or writes again ("log: ..." from the log's own thread)."""
        self._notice("log", text.removeprefix("log: "))

    def _notice(self, source: str, text: str) -> None:
        """A notice record (terminal, log, console, venue) from open() until close() (handed in: the loop publishes
        it, close() publishes those handed in after the loop's last look or when it never ran), else said on the terminal."""
        with self._notice_lock:
            if self.orchestrator is not None and not self._loop_done:
                self.orchestrator.hand_in(R.Notice(source=source, message=text))
                return
        self.echo(f"{source}: {text}")

    @contextlib.contextmanager
    def _signals(self) -> Iterator[None]:
        """SIGINT and SIGTERM end the session in order; a second SIGINT ends it at once."""
        if threading.current_thread() is not threading.main_thread():
            yield
            return

        def on_sigint(signum: int, frame: Any) -> None:
            """First Ctrl-C: orderly stop; the next one interrupts."""
            if self.stop.is_set():
                raise KeyboardInterrupt
            self.stop.set()
            self.echo(f"{self.name}: stopping (Ctrl-C again to quit at once)")

        old_int = signal.signal(signal.SIGINT, on_sigint)
        old_term = signal.signal(signal.SIGTERM, lambda *_: self.stop.set())
        try:
            yield
        finally:
            signal.signal(signal.SIGINT, old_int)
            signal.signal(signal.SIGTERM, old_term)

    def close(self) -> None:
        """Stop listening to the operator, send STOP unless standalone, close the link, the frames and perception."""
        self.stop.set()
        for hook in self.hooks:
            try:
                hook.close(self)
            except Exception as exc:  # an add-on that fails to close never keeps STOP from being sent
                self.echo(f"{self.name}: {type(hook).__name__} did not close cleanly: {exc}")
        if self._keys is not None:
            self._keys.close()
            self._keys = None
        if self._control is not None:
            self._control.close()
            self._control = None
        if self.link.up:
            if self.on_exit == "stop":
                try:
                    self.link.command(P.Stop())
                    self.echo(f"{self.name}: {EXIT_TEXT['stop']}")
                except LinkError as exc:
                    self.echo(f"{self.name}: STOP not sent ({exc}): the board falls back to greeting on its own")
            else:
                self.echo(f"{self.name}: {EXIT_TEXT['standalone']}")
        elif self._opened:
            self.echo(f"{self.name}: the board is not connected: nothing sent; it greets on its own (offline fallback)")
        self.link.close()
        with self._notice_lock:
            self._loop_done = True
            if self.orchestrator is not None:
                self.orchestrator.take_handoffs()  # notices handed in after the loop's last look, or when it never ran
        self.bus.close()  # deliver what is queued (terminal, log) and stop the subscribers' threads
        self.log.report_to(self.log.warn)
        if self.frames is not None:
            self.frames.stop()
        if self.perception is not None:
            self.perception.close()  # zxing-cpp and LiteRT objects go before the interpreter does
        self.orchestrator = None
        gc.collect()
