"""One greeting session for run and demo on one asyncio loop, the only code that touches the board link: started and stopped in one order (signals, orchestrator and microphone, link, control socket and keys, hooks); an orderly exit sends STOP unless standalone; the end of the board's simulator (the demo's scene) or a link lost for good ends it."""
from __future__ import annotations

import asyncio
import gc
import inspect
import signal
import threading
from typing import Any, Callable, Sequence, TypeVar

from .. import _protocol as P
from .. import records as R
from ..board.link import Link, LinkError, LinkEvent, describe_hello, now_ms
from ..records import RecordBus
from ..records.log import InteractionLog
from .camera import LatestImage
from .control import ControlError, ControlServer, LoopErrors
from .inputs import Inputs
from .keys import KEY_HELP, KeyReader
from .operator import Operator
from .orchestrator import Orchestrator, Summary
from .perceiver import Perception

T = TypeVar("T")
ON_EXIT = ("stop", "standalone")
EXIT_TEXT = {
    "stop": "STOP sent before closing: nothing moves, every joint holds (LED blinking 2 Hz) until seagr-host "
            "resume or the next port open, which resets an Uno",
    "standalone": "left standalone: the board greets on its own (its offline fallback) once it misses the host",
}
START_WAIT_S = 30.0  # start() waits this long for the link to come up (HELLO takes at most 3 s; perception loads first)
CLOSE_WAIT_S = 20.0  # close() waits this long for the loop to end in order (speech may take 10 s)
CALL_WAIT_S = 5.0
BOARD_LOOK_S = 0.2  # how often the loop looks whether the board's process (a simulator) has ended
BOARD_EXIT_WAIT_S = 2.0  # a port lost for good: how long its simulator may take to end before the loss is said as it is
MAIN_TASK = "seagr-session-main"


class SessionNotRunning(RuntimeError):
    """call() on a session whose loop is not running."""


class Session:
    """The parts of one greeting session, run on one asyncio loop: run() in the calling thread (the commands), or
    start() on a thread of its own and close() (tests, benches). Other threads reach the loop with call()."""

    def __init__(self, name: str, link: Link, inputs: Inputs, log: InteractionLog, *, images: LatestImage | None = None,
                 perception: Perception | None = None, speaker: Any = None, on_exit: str = "stop",
                 keys: bool = True, control: bool = True, echo: Callable[[str], None] = print,
                 hooks: Sequence[Any] = (), venue: Any = None, simulator: str | None = None,
                 board: Any = None) -> None:
        if on_exit not in ON_EXIT:
            raise ValueError(f"on_exit {on_exit!r} is not one of {', '.join(ON_EXIT)}")
        self.name, self.link, self.inputs, self.log = name, link, inputs, log
        self.images, self.perception, self.speaker = images, perception, speaker
        self.on_exit, self.echo = on_exit, echo
        self.simulator = simulator  # "native" or "avr" when the board is a simulator (the demo), for the session record
        self.board = board  # the board's process (a seagr.sim Simulator, the demo): its end ends the session
        self.board_ended: int | None = None  # its exit status, when it ended on its own during the session
        self.link_lost = False  # the link went down and does not reconnect: the session ended for it
        self._held_down: tuple[LinkEvent, float] | None = None  # a port lost while its simulator ends (said once)
        self.interrupted = False  # a second Ctrl-C ended the session at once
        self.stopped_early = False  # the operator (or a signal, or --minutes) ended the session, not its own end
        self.operator = Operator(link, self.request_stop, self._tell)
        self.bus = RecordBus()  # the session's record stream: the orchestrator publishes, every sink subscribes
        self.bus.subscribe("operator-latch", self._link_back, inline=True)
        self.venue = venue  # a VenueBridge (seagr-host run --mqtt): subscribes to the bus, obeys a venue STOP/RESUME
        self.listener = self._make_listener(inputs) if inputs.settings.listening else None  # the second turn's ears
        self.orchestrator = Orchestrator(link, images, inputs.registry, inputs.catalogue, perception, log,
                                         inputs.settings, speaker=speaker, echo=echo, bus=self.bus, venue=venue,
                                         listener=self.listener)
        if venue is not None:
            venue.attach(self.bus, self.operator, self.orchestrator.summary.fold)
        link.on_event = self._on_link_event
        if log.warn is not None:
            log.report_to(self._log_trouble, as_records=True)  # a record while the session is open: the console and the venue see it too
        self.hooks = list(hooks)  # add-ons (the operator console): await hook.open(session) after the link, hook.close first
        self._want_keys, self._want_control = keys, control
        self._keys: KeyReader | None = None
        self._control: ControlServer | None = None
        self.loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._hurry = asyncio.Event()
        self._stop_asked = threading.Event()  # asked before the loop's event existed
        self._opened = False
        self._ran = False
        self._closing = False
        self._loop_done = False  # from then on notices are said on the terminal only
        self._notice_lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._up = threading.Event()
        self._failure: BaseException | None = None
        self.hello: P.Hello | None = None
        self.summary: Summary | None = None

    def _make_listener(self, inputs: Inputs) -> Any:
        """The microphone (or the replayed --audio) with its recogniser restricted to the catalogue's languages; its
        records (R.Microphone) are published by the loop."""
        from pathlib import Path

        from ..greeting.replies import reply_languages, reply_prompt
        from ..listening.listener import Listener
        catalogue, st = inputs.catalogue, inputs.settings

        def recogniser() -> Any:
            """Made on the listener's thread when it starts (loading the model takes seconds)."""
            from ..listening.recogniser import Recogniser
            return Recogniser(reply_languages(catalogue), reply_prompt(catalogue))
        return Listener(st.mic, Path(st.audio) if st.audio else None, recogniser,
                        lambda rec: self.orchestrator.hand_in(rec))

    @property
    def hurry(self) -> asyncio.Event:
        """Set by a second Ctrl-C: the close's waits (speech, the console's browsers) end at once; STOP is still sent."""
        return self._hurry

    # --- from any thread ----------------------------------------------------------------------

    def request_stop(self) -> None:
        """End the session in order (from any thread: a key, the control socket, a signal, a timer)."""
        self._stop_asked.set()
        loop, stop = self.loop, self._stop
        if loop is not None and stop is not None:
            try:
                loop.call_soon_threadsafe(stop.set)
            except RuntimeError:  # the loop has ended already
                pass

    def call(self, fn: Callable[..., Any], *args: Any, timeout_s: float = CALL_WAIT_S) -> Any:
        """Run fn(*args) on the session's loop from another thread and wait for its result (awaited when fn is a
        coroutine function): the way tests and other threads reach the link. SessionNotRunning when it is not."""
        loop = self.loop
        if loop is None or loop.is_closed() or not loop.is_running():
            raise SessionNotRunning(f"session {self.name} is not running")

        async def on_loop() -> Any:
            """fn on the loop."""
            result = fn(*args)
            return await result if inspect.isawaitable(result) else result
        return asyncio.run_coroutine_threadsafe(on_loop(), loop).result(timeout_s)

    # --- the whole session on this thread -----------------------------------------------------

    def run(self, until_left: int | None = None, idle_after_s: float = 0.0, minutes: float | None = None,
            on_up: Callable[[P.Hello], None] | None = None) -> Summary:
        """Open the link, greet until stop (Ctrl-C, SIGTERM, the quit key, seagr-host quit, minutes) or until
        until_left visitors have left (plus idle_after_s), then close in order; all on one loop in this thread.
        LinkError when the link does not come up (after closing what was opened)."""
        loop = asyncio.new_event_loop()
        loop_errors = LoopErrors(self.echo, self.name)  # repeats counted, no traceback per failure
        loop.set_exception_handler(loop_errors)
        self._ran = True
        try:
            main = loop.create_task(self._main(until_left, idle_after_s, minutes, on_up), name=MAIN_TASK)
            return loop.run_until_complete(main)
        finally:
            left = [task for task in asyncio.all_tasks(loop) if not task.done()]
            for task in left:  # what the close left running (a request waiting for a link that never came, say)
                task.cancel()
            if left:
                loop.run_until_complete(_settle(left))
            loop.run_until_complete(loop.shutdown_asyncgens())
            loop.run_until_complete(loop.shutdown_default_executor())
            loop.close()
            loop_errors.close()
            self.loop = None
            gc.collect()

    def start(self, until_left: int | None = None, idle_after_s: float = 0.0,
              timeout_s: float = START_WAIT_S) -> P.Hello:
        """run() on a thread of its own ("seagr-session"); returns once the link is up (the open's error otherwise)."""
        def body() -> None:
            """The session's thread."""
            try:
                self.run(until_left, idle_after_s)
            except BaseException as exc:  # handed to start() or close(), which raise it in the caller
                self._failure = exc
                self._up.set()
        self._thread = threading.Thread(target=body, name="seagr-session", daemon=True)
        self._thread.start()
        if not self._up.wait(timeout_s):
            raise TimeoutError(f"session {self.name}: the link did not come up in {timeout_s:.0f} s")
        if self._failure is not None:
            raise self._failure
        assert self.hello is not None
        return self.hello

    def close(self, timeout_s: float = CLOSE_WAIT_S) -> Summary | None:
        """After start(): end the session in order and wait for its thread; the summary."""
        self.request_stop()
        if not self._ran:  # never run: what the constructor started goes
            if self.listener is not None:
                self.listener.close()
            self.orchestrator.close()
            self.bus.close()
            if self.images is not None:
                self.images.stop()
            return None
        if self._thread is not None:
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                raise TimeoutError(f"session {self.name} did not end in {timeout_s:.0f} s; it waits in "
                                   f"{_where(self._thread)}")
            self._thread = None
        return self.summary

    def join(self, timeout_s: float | None = None) -> bool:
        """After start(): wait for the session to end by itself; whether it has."""
        if self._thread is None:
            return True
        self._thread.join(timeout_s)
        return not self._thread.is_alive()

    # --- on the loop --------------------------------------------------------------------------

    async def _main(self, until_left: int | None, idle_after_s: float, minutes: float | None,
                    on_up: Callable[[P.Hello], None] | None) -> Summary:
        """Signals first, then the link, the orchestrator, the operator's ways in and the hooks; greet; close."""
        loop = asyncio.get_running_loop()
        self.loop = loop
        self.operator.start(loop)
        self._stop = asyncio.Event()
        self._hurry = asyncio.Event()  # a second Ctrl-C: the orderly close's waits end at once (STOP is still sent)
        if self._stop_asked.is_set():
            self._stop.set()
        restore = self._signals(loop)
        timer = loop.call_later(minutes * 60.0, self._stop.set) if minutes else None
        self.orchestrator.start()
        if self.listener is not None:
            self.listener.start()  # the model loads on the listener's thread while the link comes up
        if self.board is not None:
            self.orchestrator.spawn(self._watch_board(), "board-process")
        try:
            self.hello = await self.link.open()
            self._opened = True
            if self._stop.is_set():  # stopped while waiting for HELLO: nothing more is opened
                self.stopped_early = True
                self._up.set()
            else:
                await self._greet(loop, until_left, idle_after_s, on_up)
        except asyncio.CancelledError:
            if not self.interrupted:
                raise
            self.stopped_early = True
        finally:
            if timer is not None:
                timer.cancel()
            await self._close()
            restore()
        self.summary = self.orchestrator.summary
        return self.summary

    async def _greet(self, loop: asyncio.AbstractEventLoop, until_left: int | None, idle_after_s: float,
                     on_up: Callable[[P.Hello], None] | None) -> None:
        """The link is up: the operator's ways in, the hooks, the session record; greet until done."""
        assert self._stop is not None and self.hello is not None
        await self._open_controls(loop)
        for hook in self.hooks:
            opened = hook.open(self)
            if inspect.isawaitable(opened):
                await opened
        if on_up is not None:
            on_up(self.hello)
        inputs = self.inputs
        self.orchestrator.publish(R.Session(mode=self.name, hello=describe_hello(self.hello),
                                            face_policy=inputs.settings.face_policy,
                                            registry_rows=len(inputs.registry or []),
                                            registry_problems=inputs.bad_rows, cultures=list(inputs.catalogue.sources),
                                            port=self.link.port, simulator=self.simulator))
        self._up.set()
        await self._greet_until_done(until_left, idle_after_s)
        self.stopped_early = self._stop.is_set()

    async def _greet_until_done(self, until_left: int | None, idle_after_s: float) -> None:
        """Until stop, or until until_left visitors have left and idle_after_s more has passed."""
        assert self._stop is not None and self.orchestrator.left_changed is not None
        stop = self._stop
        if until_left is None:
            await stop.wait()
            return
        left = self.orchestrator.left_changed
        while not stop.is_set() and self.orchestrator.visits_left < until_left:
            left.clear()
            waits = [asyncio.ensure_future(stop.wait()), asyncio.ensure_future(left.wait())]
            await asyncio.wait(waits, return_when=asyncio.FIRST_COMPLETED)
            for w in waits:
                w.cancel()
        if not stop.is_set() and idle_after_s:
            try:
                await asyncio.wait_for(stop.wait(), idle_after_s)
            except asyncio.TimeoutError:
                pass

    async def _open_controls(self, loop: asyncio.AbstractEventLoop) -> None:
        """The control socket (seagr-host stop / resume) and the keys on the terminal."""
        if self._want_control:
            control = ControlServer(self.link.port, self.operator)
            try:
                await control.open()
                self._control = control
            except (ControlError, OSError) as exc:
                self.echo(f"{self.name}: no control socket, seagr-host stop cannot reach this session: {exc}")
        if self._want_keys and KeyReader.usable():
            self._keys = KeyReader(self.operator, loop)
            self.echo(f"{self.name}: {KEY_HELP}")

    def _signals(self, loop: asyncio.AbstractEventLoop) -> Callable[[], None]:
        """SIGINT and SIGTERM end the session in order, a second SIGINT at once; in place before the port opens.
        Only the main thread has signals: elsewhere nothing is installed. Returns what puts the old ones back."""
        if threading.current_thread() is not threading.main_thread():
            return lambda: None

        def on_sigint() -> None:
            """First Ctrl-C: orderly stop; the next one ends the waiting at once (closing still sends STOP)."""
            assert self._stop is not None
            if self._stop.is_set():
                self.interrupted = True
                self._hurry.set()
                if not self._closing:
                    for task in asyncio.all_tasks(loop):
                        if task.get_name() == MAIN_TASK:
                            task.cancel()
                return
            self._stop.set()
            self.echo(f"{self.name}: stopping (Ctrl-C again to quit at once)")

        assert self._stop is not None
        loop.add_signal_handler(signal.SIGINT, on_sigint)
        loop.add_signal_handler(signal.SIGTERM, self._stop.set)

        def restore() -> None:
            """The default handlers back."""
            for sig in (signal.SIGINT, signal.SIGTERM):
                loop.remove_signal_handler(sig)
        return restore

    def _on_link_event(self, ev: LinkEvent) -> None:
        """The link's events to the orchestrator; a link lost for good (no reconnection) ends the session: with a
        simulator behind it, its end is awaited and said as one line instead (the watcher)."""
        if ev.kind == "down" and not self.link.reconnect:
            if self.board_ended is not None or self._closing:
                return  # the board's end was said already (or the session is closing it)
            if self.board is not None:
                self._held_down = (ev, now_ms())
                return
            self.orchestrator.handle(ev)
            self._end_for_link()
            return
        self.orchestrator.handle(ev)

    def _end_for_link(self) -> None:
        """The link is down and does not reconnect: nothing will come back, so the session ends in order."""
        assert self._stop is not None
        if not self._stop.is_set():
            self.link_lost = True
            self.orchestrator.publish(R.Notice(source=self.name, message=(
                "the board's link is lost and this session does not reconnect: closing")))
            self._stop.set()

    async def _watch_board(self) -> None:
        """The board's process (a simulator): when it ends on its own (the demo's scene is over, or it failed), said in
        one line, reaped, and the session ends; a port lost while it still runs is said as it is after a while."""
        assert self._stop is not None
        while not self._closing:
            await asyncio.sleep(BOARD_LOOK_S)
            status = self.board.exit_status()  # reaps it: no zombie is left behind
            if status is not None:
                self.board_ended = status
                self._held_down = None
                if not self._stop.is_set():
                    why = "the scene is over" if status == 0 else "the simulator failed"
                    self.orchestrator.publish(R.Notice(source=self.name, message=(
                        f"{why}: {self.board.exit_text()}; closing")))
                    self._stop.set()
                return
            if self._held_down is not None and now_ms() - self._held_down[1] > BOARD_EXIT_WAIT_S * 1000.0:
                ev, self._held_down = self._held_down[0], None
                self.orchestrator.handle(ev)
                self._end_for_link()

    def _link_back(self, record: R.Record) -> None:
        """A board that reset or came back has forgotten STOP: the operator sends a latched one again (inline on the loop)."""
        self.operator.seen(record)
        if isinstance(record, R.LinkChange) and record.state in ("up", "reset") and self.operator.latch is not None:
            self.orchestrator.spawn(self.operator.link_back(record.state), "stop-again")

    def _tell(self, text: str) -> None:
        """What the operator did."""
        self._notice("operator", text)

    def _log_trouble(self, text: str) -> None:
        """A log target that cannot be written, or writes again ("log: ..." from the log's own thread)."""
        self._notice("log", text.removeprefix("log: "))

    def _notice(self, source: str, text: str) -> None:
        """A notice record (terminal, log, console, venue) while the loop runs, else said on the terminal."""
        with self._notice_lock:
            if not self._loop_done and self.orchestrator.hand_in(R.Notice(source=source, message=text)):
                return
        self.echo(f"{source}: {text}")

    async def _close(self) -> None:
        """Hooks first, then the keys and the socket, the orchestrator, STOP unless standalone, the link, speech, the
        records, camera, perception; a step that fails is said and the next steps still run (STOP above all)."""
        assert self._stop is not None
        self._stop.set()
        self._closing = True
        for hook in self.hooks:
            await self._step(f"{type(hook).__name__} did not close cleanly", self._close_hook, hook)
        if self._keys is not None:
            await self._step("the keys did not close cleanly", self._keys.close)
            self._keys = None
        if self._control is not None:
            await self._step("the control socket did not close cleanly", self._control.close)
            self._control = None
        await self._step("the orchestrator did not stop cleanly", self.orchestrator.stop, self._hurry)
        if self.listener is not None:
            await self._step("the microphone did not close cleanly", asyncio.to_thread, self.listener.close)
        if self.link.up:
            if self.on_exit == "stop":
                try:
                    await self.link.command(P.Stop())
                    self.echo(f"{self.name}: {EXIT_TEXT['stop']}")
                except LinkError as exc:
                    self.echo(f"{self.name}: STOP not sent ({exc}): the board falls back to greeting on its own")
            else:
                self.echo(f"{self.name}: {EXIT_TEXT['standalone']}")
        elif self._opened and self.board_ended is None and not self.link_lost:
            self.echo(f"{self.name}: the board is not connected: nothing sent; it greets on its own (offline fallback)")
        await self._step("the link did not close cleanly", self.link.close)
        if self.speaker is not None and hasattr(self.speaker, "close"):
            # its last reports come back as records before the bus closes; never longer than a phrase's synthesis
            await self._step("speech did not end cleanly", asyncio.to_thread, self.speaker.close,
                             0.0 if self._hurry.is_set() else None)
        await asyncio.sleep(0)  # the callbacks handed in before this point are published now
        with self._notice_lock:
            self._loop_done = True
        self.bus.close()  # deliver what is queued (terminal, log) and stop the subscribers' threads
        self.log.report_to(self.log.warn)
        if self.images is not None:
            await self._step("the camera did not stop cleanly", asyncio.to_thread, self.images.stop)
        if self.perception is not None:
            self.perception.close()  # zxing-cpp and LiteRT objects go before the interpreter does

    async def _close_hook(self, hook: Any) -> None:
        """One hook's close (a coroutine or not)."""
        closed = hook.close(self)
        if inspect.isawaitable(closed):
            await closed

    async def _step(self, failed: str, fn: Callable[..., Any], *args: Any) -> None:
        """One step of the close: awaited when it is a coroutine; its failure said, never the end of the close."""
        try:
            result = fn(*args)
            if inspect.isawaitable(result):
                await result
        except Exception as exc:  # the next steps (STOP, closing the link and the log) must still run
            self.echo(f"{self.name}: {failed}: {type(exc).__name__}: {exc}")

async def _settle(tasks: list[asyncio.Task[Any]]) -> None:
    """Let cancelled tasks end (whatever they end with)."""
    await asyncio.gather(*tasks, return_exceptions=True)


def _where(thread: threading.Thread) -> str:
    """Where a thread is now: its innermost frames, for a session that does not end (a bug to find)."""
    import sys
    import traceback
    frame = sys._current_frames().get(thread.ident or 0)
    if frame is None:
        return "(gone)"
    return " <- ".join(f"{f.name} ({f.filename.rsplit('/', 1)[-1]}:{f.lineno})"
                       for f in reversed(traceback.extract_stack(frame)[-6:]))
