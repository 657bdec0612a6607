"""AVR only: free stack and loop time with everything at once, measured by seagr-simavr on the real binary (the native core has no stack or cycles to measure)."""
from __future__ import annotations

import time

from hil import Simavr, record

from seagr import _protocol as P
from seagr.board.blocking import BlockingLink as Link

E = P.EventKind
STACK_MIN_BYTES = 512  # DESIGN section 5: free stack under load
LOOP_SANITY_US = 5000  # a generous bound (the 1 ms target is reported by the bench, not asserted)
ARRIVE = "0 distance 3500\n80 distance "  # the visitor arrives after the first ping (one inside at boot is not greeted)


def test_stack_and_loop_under_load():
    """Everything at once: host link up, a GREET, valid-frame and garbage floods, a visitor who comes too
    close, the sonar stuck then fine. Free stack stays >= 512 B; the loop never blocks (generous bound)."""
    scenario = f"{ARRIVE}1500\n2500 distance 300\n3500 fault stuck\n4200 fault none\n4300 distance 1500\n"
    with Simavr(scenario, speed=1.0, label="load") as sim:
        with Link(sim.pty, reconnect=False) as link:
            while True:
                ev = link.next_event(10)
                assert ev is not None, "no zone_entered"
                if ev.kind == "event" and ev.board_event.event == E.ZONE_ENTERED:
                    break
            link.greet(3, P.Gesture.DEFAULT, 32768, 32768, P.Tone.NORMAL)
            noise = bytes((i * 37 + 11) % 256 for i in range(600))
            for _ in range(5):
                link.send_raw(noise + b"\x00")  # raw garbage through the link's own port
                for key in range(1, 8):
                    link.config_get(key, 0)
                time.sleep(0.2)
            sim.wait_sim_ms(4800)
            status = link.status()
        m = sim.stats()
    assert status.greetings == 1 and status.step_backs >= 1 and status.sonar_stuck >= 1
    assert m["free_stack_bytes"] >= STACK_MIN_BYTES, f"free stack {m['free_stack_bytes']:.0f} B"
    # painting cross-checks the lowest stack pointer: the stack cannot have written below it, and the deepest
    # frames leave unwritten at most the link's two wire-sized buffers (a frame and its COBS encoding, reserved
    # whole, written as far as the frame reaches) and a handler's locals
    unwritten_max = 2 * P.MAX_WIRE_BYTES + 32
    assert m["free_stack_bytes"] <= m["free_stack_painted_bytes"] <= m["free_stack_bytes"] + unwritten_max
    assert m["loop_max_us"] <= LOOP_SANITY_US, f"a loop iteration took {m['loop_max_us']} us"
    assert m["resets"] == 0
    record("load", free_stack_bytes=m["free_stack_bytes"], loop_max_us=m["loop_max_us"],
           loop_over_1ms=m["loop_over_1ms"])
