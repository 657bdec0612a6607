"""The firmware's host link: a duplicate re-answered, not rerun (on both boards: tests/board.py); HELLO, ACK/NACK once per intact frame, NACK reasons, heartbeats, host loss and counters on the native core, frame by frame in virtual time."""
from __future__ import annotations

import pytest
from cobs import cobs
from fwsim import FAULT_NOECHO

from seagr import _protocol as P
from seagr.board.frame import crc16, encode, encode_message

R = P.NackReason
pytestmark = pytest.mark.sim_world(distance_mm=1500, host_online=False)  # a visitor there since power on, the host silent
GREET_OK = dict(culture_id=0, gesture=0, alpha_q15=32768, beta_q15=32768, tone=0)


def test_boot_hello_first_with_schema_hash_and_simulator_capability(sim):
    first = sim.frames[0].msg
    assert isinstance(first, P.Hello)
    assert first.schema_hash == P.SCHEMA_HASH and first.proto_version == P.PROTO_VERSION
    assert first.culture_count == len(P.CULTURES)
    assert first.capabilities & P.Capability.SIMULATOR and first.capabilities & P.Capability.EEPROM_CONFIG
    # blank EEPROM: the defaults are loaded and said so, right after HELLO
    assert sim.frames[1].msg.event == P.EventKind.CONFIG_DEFAULTS


def test_hello_req_acked_then_hello(sim):
    start = len(sim.frames)
    sim.command(P.HelloReq(), seq=7)
    got = [r.msg for r in sim.frames[start:]]
    assert got[0] == P.Ack(7, P.HelloReq.ID)
    assert isinstance(got[1], P.Hello)


def test_heartbeats_every_250_ms(sim):
    sim.advance_ms(2600)
    times = [m.uptime_ms for m in sim.of_type(P.Heartbeat)]
    assert times[:10] == [250 * (i + 1) for i in range(10)]


@pytest.mark.parametrize("msg, reason", [
    (P.Greet(culture_id=len(P.CULTURES), gesture=0, alpha_q15=32768, beta_q15=32768, tone=0), R.BAD_CULTURE),
    (P.Greet(culture_id=0, gesture=P.Gesture.REST, alpha_q15=32768, beta_q15=32768, tone=0), R.BAD_GESTURE),
    (P.Greet(culture_id=0, gesture=P.Gesture.STEP_BACK, alpha_q15=32768, beta_q15=32768, tone=0), R.BAD_GESTURE),
    (P.Greet(culture_id=0, gesture=0, alpha_q15=0, beta_q15=32768, tone=0), R.BAD_ALPHA),
    (P.Greet(culture_id=0, gesture=0, alpha_q15=32769, beta_q15=32768, tone=0), R.BAD_ALPHA),
    (P.Greet(culture_id=0, gesture=0, alpha_q15=32768, beta_q15=0, tone=0), R.BAD_BETA),
    (P.Greet(culture_id=0, gesture=0, alpha_q15=32768, beta_q15=40000, tone=0), R.BAD_BETA),
    (P.Greet(culture_id=0, gesture=0, alpha_q15=32768, beta_q15=32768, tone=2), R.BAD_TONE),
    (P.Greet(**GREET_OK), R.WRONG_STATE),  # nobody engaged yet
    (P.ConfigGet(key=0, index=0), R.BAD_KEY),
    (P.ConfigGet(key=P.ConfigKey.D_MIN_MM, index=1), R.BAD_KEY),
    (P.ConfigGet(key=P.ConfigKey.SERVO_MIN_US, index=6), R.BAD_KEY),
    (P.ConfigSet(key=P.ConfigKey.D_MIN_MM, index=0, value=50), R.BAD_VALUE),
    (P.ConfigSet(key=P.ConfigKey.D_MIN_MM, index=0, value=2450), R.BAD_VALUE),  # d_min + hysteresis >= d_max
    (P.ConfigSet(key=P.ConfigKey.SERVO_DIRECTION, index=0, value=0), R.BAD_VALUE),
    (P.ConfigSet(key=P.ConfigKey.SERVO_MAX_US, index=2, value=2600), R.BAD_VALUE),
    (P.ConfigSet(key=P.ConfigKey.SERVO_NEUTRAL_US, index=1, value=700), R.BAD_VALUE),  # below its min
    (P.ConfigSet(key=P.ConfigKey.BASE_FITTED, index=0, value=-1), R.BAD_VALUE),
])
def test_nack_reasons(sim, msg, reason):
    sim.hello()
    before = sim.status()
    start = len(sim.frames)
    seq = sim.send(msg)
    sim.advance_ms(15)
    assert sim.answer_to(seq, msg.ID, start) == [P.Nack(seq, msg.ID, reason)]
    after = sim.status()
    assert after.nacks_sent == before.nacks_sent + 1
    assert after.greetings == 0 and not sim.events(P.EventKind.GESTURE_STARTED)


def test_unknown_and_firmware_only_ids_and_bad_length_are_nacked(sim):
    start = len(sim.frames)
    sim.feed(encode(0x7E, 1, b""))
    sim.feed(encode(P.Hello.ID, 2, bytes(10)))           # a firmware message sent by the host
    sim.feed(encode(P.Greet.ID, 3, bytes(6)))            # one byte short
    sim.feed(encode(P.StatusReq.ID, 4, b"\x01"))          # one byte too many
    sim.advance_ms(20)
    answers = [r.msg for r in sim.frames[start:] if isinstance(r.msg, (P.Ack, P.Nack))]
    assert answers == [P.Nack(1, 0x7E, R.UNKNOWN_MSG), P.Nack(2, P.Hello.ID, R.UNKNOWN_MSG),
                       P.Nack(3, P.Greet.ID, R.BAD_LENGTH), P.Nack(4, P.StatusReq.ID, R.BAD_LENGTH)]


def test_damaged_frames_get_no_answer_and_are_counted(sim):
    raw = bytes((P.Heartbeat.ID, 9, 1, 2, 3, 4))
    start = len(sim.frames)
    sim.feed(cobs.encode(raw + ((crc16(raw) ^ 1).to_bytes(2, "big"))) + b"\x00")  # CRC
    sim.feed(b"\x05\x01\x00")                 # COBS (code promises more bytes than the frame has)
    sim.feed(b"\x02\x01\x00")                 # short: one raw byte
    sim.feed(b"\x01" * 80 + b"\x00")          # oversize
    sim.advance_ms(20)
    assert not [r for r in sim.frames[start:] if isinstance(r.msg, (P.Ack, P.Nack))]
    st = sim.status()
    assert (st.rx_crc_errors, st.rx_cobs_errors, st.rx_short, st.rx_oversize) == (1, 1, 1, 1)


def test_every_intact_frame_answered_exactly_once_before_its_report(sim):
    start = len(sim.frames)
    msgs = [P.HelloReq(), P.Heartbeat(1), P.StatusReq(), P.ConfigGet(P.ConfigKey.DWELL_MS, 0), P.Resume(),
            P.ConfigSet(P.ConfigKey.LEAVE_MS, 0, 1200)]
    seqs = [sim.send(m) for m in msgs]
    sim.advance_ms(30)
    got = [r.msg for r in sim.frames[start:] if not isinstance(r.msg, (P.Heartbeat, P.Event))]
    for seq, m in zip(seqs, msgs):
        assert sim.answer_to(seq, m.ID, start) == [P.Ack(seq, m.ID)]
    kinds = [type(g).__name__ for g in got]
    assert kinds == ["Ack", "Hello", "Ack", "Ack", "Status", "Ack", "Config", "Ack", "Ack", "Config"]
    assert got[6] == P.Config(P.ConfigKey.DWELL_MS, 0, 300) and got[9] == P.Config(P.ConfigKey.LEAVE_MS, 0, 1200)


def test_duplicate_is_reanswered_not_rerun(board):
    """On both boards: a STATUS_REQ arriving twice with one seq (a retransmission after a lost ACK) is ACKed twice,
    reported once and counted as a duplicate."""
    start = len(board.messages())
    seq = board.send(P.StatusReq())
    board.write(encode_message(P.StatusReq(), seq))
    board.advance_until(lambda: len([m for m in board.messages()[start:] if isinstance(m, P.Ack)]) >= 2, 200)
    status = board.status()
    got = board.messages()[start:]
    acks = [m for m in got if isinstance(m, (P.Ack, P.Nack)) and m.acked_seq == seq]
    assert acks == [P.Ack(seq, P.StatusReq.ID)] * 2
    assert len([m for m in got if isinstance(m, P.Status)]) == 2  # the first copy's (the second is not rerun), status()'s
    assert status.duplicates == 1


def test_duplicate_is_reacked_and_not_rerun(sim):
    sim.hello()
    sim.engage()
    greet = P.Greet(**GREET_OK)
    start = len(sim.frames)
    sim.send(greet, seq=42)
    sim.advance_ms(5)
    sim.send(greet, seq=42)  # the host's retransmission after a lost ACK
    sim.advance_ms(5)
    sim.send(greet, seq=42)
    sim.advance_ms(20)
    assert sim.answer_to(42, P.Greet.ID, start) == [P.Ack(42, P.Greet.ID)] * 3
    assert len(sim.events(P.EventKind.GESTURE_STARTED, start)) == 1
    st = sim.status()
    assert st.duplicates == 2 and st.greetings == 1


def test_duplicate_of_a_nack_repeats_the_nack(sim):
    bad = P.Greet(culture_id=200, gesture=0, alpha_q15=1, beta_q15=1, tone=0)
    start = len(sim.frames)
    sim.send(bad, seq=5)
    sim.send(bad, seq=5)
    sim.advance_ms(20)
    assert sim.answer_to(5, P.Greet.ID, start) == [P.Nack(5, P.Greet.ID, R.BAD_CULTURE)] * 2


def test_same_seq_different_message_is_not_a_duplicate(sim):
    start = len(sim.frames)
    sim.send(P.StatusReq(), seq=3)
    sim.send(P.Heartbeat(0), seq=3)
    sim.advance_ms(20)
    assert sim.answer_to(3, P.StatusReq.ID, start) == [P.Ack(3, P.StatusReq.ID)]
    assert sim.answer_to(3, P.Heartbeat.ID, start) == [P.Ack(3, P.Heartbeat.ID)]
    assert sim.status().duplicates == 0


def test_hello_req_clears_duplicate_memory(sim):
    start = len(sim.frames)
    sim.send(P.StatusReq(), seq=1)
    sim.send(P.HelloReq(), seq=2)
    sim.send(P.StatusReq(), seq=1)  # a restarted host reusing seq 1: run again
    sim.advance_ms(20)
    assert len(sim.of_type(P.Status, start)) == 2


def test_host_lost_after_one_second_of_silence_and_found_again(sim):
    t_sent = sim.now_us
    sim.hello()  # its last byte arrives 6 byte times (0.5 ms) later
    sim.run_until(lambda: sim.events(P.EventKind.HOST_LOST), 3000, step_ms=1, heartbeat_ms=None)
    lost_ms = (sim.now_us - t_sent) / 1000
    assert 1000.5 <= lost_ms <= 1002
    start = len(sim.frames)
    seq = sim.send(P.Heartbeat(0))
    sim.advance_ms(10)
    got = [r.msg for r in sim.frames[start:]]
    ack = got.index(P.Ack(seq, P.Heartbeat.ID))
    found = [i for i, m in enumerate(got) if isinstance(m, P.Event) and m.event == P.EventKind.HOST_FOUND]
    assert len(found) == 1 and found[0] > ack


def test_status_flags_and_counters(sim):
    sim.hello()
    st = sim.status()
    assert st.flags & P.StatusFlag.HOST_ONLINE and st.flags & P.StatusFlag.CONFIG_DEFAULT
    assert not st.flags & P.StatusFlag.LATCHED
    sim.command(P.Stop())
    assert sim.status().flags & P.StatusFlag.LATCHED
    sim.fault(FAULT_NOECHO)  # the echo never rises: a dead sensor
    sim.run(1500)
    st = sim.status()
    assert st.flags & P.StatusFlag.SENSOR_FAULT and st.sonar_timeouts >= 25


def test_burst_of_commands_answered_in_order_without_drops(sim):
    """Six STATUS_REQ back to back need 6 x 45 B of answers, more than the 64 B UART buffer: the core queues
    its frames and reads no further command until there is room, so nothing is lost."""
    sim.hello()
    start = len(sim.frames)
    seqs = [sim.send(P.StatusReq()) for _ in range(6)]
    sim.advance_ms(100)
    got = [r.msg for r in sim.frames[start:] if isinstance(r.msg, (P.Ack, P.Status))]
    assert [type(m).__name__ for m in got] == ["Ack", "Status"] * 6
    assert [m.acked_seq for m in got[::2]] == seqs
    assert sim.status().tx_dropped == 0
