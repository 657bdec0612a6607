"""Run the firmware simulator (the native core, or the real AVR binary under simavr) and print the pty to connect to; or --session: a scripted session against it."""
from __future__ import annotations

import argparse
import signal
import sys

from ..paths import existing_file

HELP = "run the firmware simulator and print its pty (or run a scripted --session)"
FAR_MM = 3500  # where --session's visitor is first seen: beyond d_max and its hysteresis
SEEN_WITHIN_MM = 100
SEEN_WAIT_S = 5.0
STATUS_EVERY_S = 0.05


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of sim."""
    parser.add_argument("--firmware", choices=("native", "avr"), default="native",
                        help="native: build/native/seagr-fwsim (default); avr: build/avr/seagr-simavr running build/avr/seagr.elf")
    parser.add_argument("--scenario", type=existing_file, help="scenario file: `<t_ms> <command>` lines (distance, walk, fault, estop, quit)")
    parser.add_argument("--speed", type=float, default=1.0, help="1 = real time (default), 0 = as fast as possible")
    parser.add_argument("--estop", choices=("closed", "open"), default="closed",
                        help="the e-stop loop on D7 at every board start: closed (default, the robot may move) or open (stopped)")
    parser.add_argument("--trace", action="store_true", help="print servo pulse changes and target moves")
    parser.add_argument("--session", action="store_true",
                        help="connect, walk a visitor in, GREET, and print what the firmware did, then exit")


def run(args: argparse.Namespace) -> int:
    """Start the simulator; forward stdin lines to it (its answers are printed as they come), or run the scripted session.
    SIGTERM, like Ctrl-C, stops the simulator before seagr-host exits."""
    from ..errors import CliError
    from ..sim.simulator import Simulator, SimulatorError

    def on_sigterm(signum, frame) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, on_sigterm)
    live = not args.session
    try:
        sim = Simulator(args.firmware, scenario=args.scenario, speed=args.speed, trace=args.trace, estop=args.estop,
                        on_line=(lambda line: print(line, flush=True)) if live else None,
                        on_error=(lambda line: print(f"sim: {line}", file=sys.stderr, flush=True)) if live else None)
    except SimulatorError as exc:
        signal.signal(signal.SIGTERM, previous)
        raise CliError(str(exc)) from None
    try:
        if args.session:
            return _session(sim)
        print(f"PTY {sim.pty}", flush=True)
        print(f"sim: {args.firmware} firmware on {sim.pty}; connect with: seagr-host run --port {sim.pty} ...", flush=True)
        print("sim: type control commands (distance MM, walk MM MS, fault none|noecho|stuck, estop open|closed, "
              "stats, quit)", flush=True)
        for line in sys.stdin:
            if not sim.alive():
                break
            try:
                sim.send(line)
            except SimulatorError as exc:
                raise CliError(str(exc)) from None
            if line.strip() == "quit":
                break
        else:
            if args.scenario and sim.alive():
                print("sim: end of input: the scenario goes on until its quit (Ctrl-C or SIGTERM stops it)", flush=True)
                sim.proc.stdin.close()
                sim.proc.wait()
            else:
                print("sim: end of input: stopping the simulator", flush=True)
    finally:
        sim.stop()
        signal.signal(signal.SIGTERM, previous)
    return 0


def _session(sim) -> int:
    """HELLO, STATUS, a visitor seen far away, then at 1.5 m, GREET on zone entered, the gesture's events, STATUS."""
    import time

    from .. import _protocol as P
    from ..board.blocking import BlockingLink
    from ..board.link import LinkError, describe_hello
    from ..errors import CliError

    link = BlockingLink(sim.pty, reconnect=False)
    try:
        t0 = time.monotonic()
        hello = link.open()
        print(f"session: HELLO after {(time.monotonic() - t0) * 1000:.0f} ms: {describe_hello(hello)}")
        st = link.status()
        print(f"session: gate {P.GateState(st.gate_state).name.lower()}, distance {st.distance_mm} mm")
        # A visitor inside the zone at boot is not greeted until they leave and come back: first the board sees
        # the visitor far away (its first echo, beyond d_max), then they walk up.
        sim.send(f"distance {FAR_MM}")
        if not _wait_status(link, lambda s: abs(s.distance_mm - FAR_MM) <= SEEN_WITHIN_MM, SEEN_WAIT_S):
            raise CliError(f"the board's sonar did not see the visitor at {FAR_MM} mm within {SEEN_WAIT_S:.0f} s")
        sim.send("distance 1500")
        print("session: visitor placed at 1500 mm")
        deadline = time.monotonic() + 8.0
        greeted = False
        while time.monotonic() < deadline:
            ev = link.next_event(0.2)
            if ev is None or ev.kind != "event":
                continue
            be = ev.board_event
            kind = P.EventKind(be.event).name.lower()
            print(f"session: [{be.time_ms:6d} ms] {kind} (gate {P.GateState(be.gate_state).name.lower()}, {be.distance_mm} mm)")
            if be.event == P.EventKind.ZONE_ENTERED and not greeted:
                rtt = link.greet(5, P.Gesture.DEFAULT, P.Q15_FALLBACK, P.Q15_FALLBACK, P.Tone.NORMAL)
                greeted = True
                print(f"session: GREET culture france (nod), alpha = beta = 0.85: ACK in {rtt:.1f} ms")
            if be.event in (P.EventKind.GESTURE_DONE, P.EventKind.FALLBACK_USED) and greeted:
                break
        st = link.status()
        print(f"session: greetings {st.greetings}, fallbacks {st.fallbacks}, crc errors {st.rx_crc_errors}, "
              f"duplicates {st.duplicates}; host retransmits {link.stats.retransmits}")
        if sim.trace():
            print("\n".join(f"sim: {x}" for x in sim.trace()[-10:]))
        return 0 if greeted else 1
    except LinkError as exc:
        raise CliError(f"link: {exc}") from None
    finally:
        link.close()


def _wait_status(link, ok, timeout_s: float) -> bool:
    """Poll STATUS until ok(status) or timeout_s."""
    import time
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if ok(link.status()):
            return True
        time.sleep(STATUS_EVERY_S)
    return False
