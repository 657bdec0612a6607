"""HIL tests of the link on the real AVR binary under simavr: boot HELLO, schema, floods of garbage and of valid frames, the GREET->ACK time on the simulated wire."""
from __future__ import annotations

import random
from collections import Counter

from cobs import cobs
from hil import NEUTRAL_US, SERVO_JITTER_US, RawClient, Simavr, record
from polling import wait_until

from seagr import _protocol as P
from seagr.board import frame
from seagr.board.blocking import BlockingLink as Link

JOINTS = (P.Servo.HEAD, P.Servo.TORSO, P.Servo.LEFT_SHOULDER, P.Servo.RIGHT_SHOULDER, P.Servo.RIGHT_ELBOW)


def assert_no_motion(sim: Simavr) -> None:
    """Every joint held its neutral pulse (to within an interrupt-delayed edge) and the base stayed off."""
    for ch in JOINTS:
        series = sim.servo_series(ch)
        assert series, f"servo {ch.name} never pulsed"
        assert all(abs(us - NEUTRAL_US) <= SERVO_JITTER_US for _, us in series), f"servo {ch.name} moved: {series}"
    assert all(us == 0 for _, us in sim.servo_series(P.Servo.BASE)), "the base drive moved"


def test_boot_hello_through_the_host_link():
    """Opening the pty resets the board; the host's Link gets HELLO with our schema, then STATUS answers."""
    with Simavr(speed=1.0, label="boot") as sim:
        with Link(sim.pty, reconnect=False) as link:
            hello = link.hello
            assert hello is not None
            assert hello.schema_hash == P.SCHEMA_HASH
            assert hello.proto_version == P.PROTO_VERSION
            assert hello.culture_count == len(P.CULTURES)
            assert not hello.capabilities & P.Capability.SIMULATOR, "the AVR binary claims to be a simulator"
            rtt_ms, _ = link.command(P.Heartbeat(1234))
            assert rtt_ms < 1000
            status = link.status()
            assert status.gate_state == P.GateState.IDLE
            assert status.flags & P.StatusFlag.HOST_ONLINE
            assert status.uptime_ms < 5000
        stats = sim.stats()
    assert stats["resets"] == 0
    assert sim.run.errors == []


def test_reopening_the_port_resets_the_board_and_hello_comes_again():
    """Each open of the port is an Uno reset: HELLO arrives fresh each time, uptime starts again."""
    with Simavr(speed=0.0, label="reopen") as sim:
        for attempt in range(2):
            with RawClient(sim.pty) as c:
                hello = c.wait_for(lambda m: isinstance(m, P.Hello), 10)
                assert hello.schema_hash == P.SCHEMA_HASH
                status = c.request(P.StatusReq(), 1, P.Status)
                assert status.uptime_ms < 3000, f"open {attempt}: board was not reset"
            sim.wait_held()
        assert sim.stats()["resets"] == 1


def _garbage(rng: random.Random, n: int) -> bytes:
    """Random bytes cut by delimiters: too long, too short, bad COBS, bad CRC, and plain noise."""
    out = bytearray(b"\x00")
    while len(out) < n:
        kind = rng.random()
        if kind < 0.15:
            out += bytes(rng.randrange(1, 256) for _ in range(rng.randrange(70, 120)))  # oversize
        elif kind < 0.3:
            out += cobs.encode(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 4))))  # short
        elif kind < 0.6:
            out += cobs.encode(bytes(rng.randrange(256) for _ in range(rng.randrange(4, 40))))  # CRC
        else:
            out += bytes(rng.randrange(0, 256) for _ in range(rng.randrange(4, 40)))  # noise
        out += b"\x00"
    return bytes(out)


def test_garbage_flood_is_counted_exactly_and_moves_nothing():
    """3 KB of garbage at full baud: the firmware's error counters equal the host decoder's, no reset, no motion."""
    rng = random.Random(4)
    stream = _garbage(rng, 3000)
    expected = Counter(i for i in frame.Decoder().feed(stream) if isinstance(i, frame.RxError))
    assert all(expected[k] for k in frame.RxError), expected
    with Simavr(speed=0.0, label="garbage") as sim, RawClient(sim.pty) as c:
        c.wait_for(lambda m: isinstance(m, P.Hello))
        # The garbage is random: by chance a piece could be a valid frame; the host decoder says how many.
        valid_by_chance = [i for i in frame.Decoder().feed(stream) if isinstance(i, frame.Frame)]
        t0_ms = sim.sim_ms()
        c.write(stream)
        sim.wait_sim_ms(t0_ms + len(stream) * 10 / P.BAUD * 1000 + 300)
        status = c.request(P.StatusReq(), 7, P.Status)
        hellos = len(c.messages(P.Hello))
    assert status.rx_oversize == expected[frame.RxError.OVERSIZE]
    assert status.rx_short == expected[frame.RxError.SHORT]
    assert status.rx_cobs_errors == expected[frame.RxError.COBS]
    assert status.rx_crc_errors == expected[frame.RxError.CRC]
    assert status.nacks_sent == len(valid_by_chance)
    assert hellos == 1, "the board reset during the flood"
    assert status.gate_state == P.GateState.IDLE
    assert_no_motion(sim)
    assert sim.run.measures["resets"] == 0


def test_valid_frame_flood_gets_one_answer_each_and_no_motion():
    """400 valid frames back to back: each is answered once by seq with the right NACK reason; counters agree."""
    good_greet = P.Greet(1, P.Gesture.DEFAULT, 32768, 32768, P.Tone.NORMAL)
    cases = [
        (P.Greet.ID, good_greet.pack(), P.NackReason.WRONG_STATE),  # valid GREET, but nobody is engaged
        (0x7E, b"\x01\x02\x03", P.NackReason.UNKNOWN_MSG),
        (P.Ack.ID, P.Ack(1, 2).pack(), P.NackReason.UNKNOWN_MSG),  # a firmware-only message from the host
        (P.Greet.ID, good_greet.pack()[:5], P.NackReason.BAD_LENGTH),
        (P.Greet.ID, P.Greet(99, 0, 32768, 32768, 0).pack(), None),  # bad culture (or wrong state first)
    ]
    rng = random.Random(11)
    sent: list[tuple[int, int, P.NackReason | None]] = []
    wire = bytearray()
    for i in range(400):
        msg_id, payload, reason = cases[rng.randrange(len(cases))]
        seq = i % 256
        wire += frame.encode(msg_id, seq, payload)
        sent.append((seq, msg_id, reason))
    with Simavr(speed=0.0, label="valid-flood") as sim, RawClient(sim.pty) as c:
        c.wait_for(lambda m: isinstance(m, P.Hello))
        start = c.count()
        t0_ms = sim.sim_ms()
        c.write(bytes(wire))
        sim.wait_sim_ms(t0_ms + len(wire) * 10 / P.BAUD * 1000 + 300)
        assert wait_until(lambda: len(c.messages(P.Ack) + c.messages(P.Nack)) >= len(sent), 10), "answers missing"
        before_status = c.count()
        status = c.request(P.StatusReq(), 200, P.Status)
        answers = [(s, m) for s, m in c.messages()[start:before_status] if isinstance(m, (P.Ack, P.Nack))]
        hellos = len(c.messages(P.Hello))
    assert len(answers) == len(sent), f"{len(answers)} answers to {len(sent)} frames (tx_dropped {status.tx_dropped})"
    for (seq, msg_id, reason), (_, ans) in zip(sent, answers):
        assert isinstance(ans, P.Nack), f"seq {seq} msg 0x{msg_id:02X} was accepted"
        assert (ans.acked_seq, ans.acked_msg) == (seq, msg_id)
        if reason is not None:
            assert ans.reason == reason, f"seq {seq} msg 0x{msg_id:02X}: {P.NackReason(ans.reason).name}"
        else:
            assert ans.reason in (P.NackReason.BAD_CULTURE, P.NackReason.WRONG_STATE)
    assert status.nacks_sent == len(sent)
    assert status.rx_crc_errors == status.rx_cobs_errors == status.rx_short == status.rx_oversize == 0
    assert status.duplicates == 0
    assert status.greetings == 0
    assert hellos == 1, "the board reset during the flood"
    assert_no_motion(sim)


GREET_WIRE_MS = (13 + 8) * 10 / P.BAUD * 1000  # GREET 13 B + ACK 8 B on the wire: 1.82 ms


def test_greet_is_acked_within_two_wire_times():
    """AVR only (the native board's bytes have no wire times): a GREET's ACK starts back on the simulated wire within
    the frames' own transfer time plus 1 ms, for each of two greetings."""
    from board import AvrBoard

    rtts = []
    for culture in (P.CULTURES[0], P.CULTURES[3]):
        board = AvrBoard("0 distance 3500\n80 distance 1500\n", trace_uart=True, label=f"greet-ack-{culture['key']}")
        try:
            board.hello()
            board.wait_event(P.EventKind.ZONE_ENTERED, 1500)
            greet = P.Greet(culture["id"], P.Gesture.DEFAULT, P.Q15_ONE, P.Q15_ONE, P.Tone.NORMAL)
            assert isinstance(board.request(greet), P.Ack)
            board.wait_event(P.EventKind.GESTURE_STARTED, 500)
            greets = [u for u in board.sim.uart_frames("rx") if isinstance(u.decoded(), frame.Frame)
                      and u.decoded().msg_id == P.Greet.ID]
            assert len(greets) == 1, "GREET never reached the board, or more than once"
            seq = greets[0].decoded().seq
            acks = [u for u in board.sim.uart_frames("tx") if u.start_us > greets[0].start_us
                    and isinstance(u.decoded(), frame.Frame) and u.decoded().msg_id == P.Ack.ID
                    and u.decoded().message().acked_seq == seq]
            assert acks, "no ACK for the GREET on the wire"
            rtts.append((acks[0].end_us - greets[0].start_us) / 1000.0)
        finally:
            board.close()
        record(f"greet-ack-{culture['key']}", greet_ack_rtt_ms=rtts[-1], wire_ms=GREET_WIRE_MS)
    assert max(rtts) <= 2 * GREET_WIRE_MS + 1.0, f"GREET->ACK {rtts} ms on the wire"
