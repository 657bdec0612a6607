"""The link client over real ptys with pyserial (through BlockingLink, its loop on a thread): HELLO on open or on request, schema refusal, ACK/NACK, retransmission, heartbeats, reconnection, the one-owner check."""
from __future__ import annotations

import os
import time

import pytest
from fwpeer import FirmwarePeer

from seagr import _protocol as P
from seagr.board import frame
from seagr.board.blocking import BlockingLink as Link
from seagr.board.link import LinkDown, NackError, PortDown, SchemaMismatch
from polling import wait_until
from seagr.sim.simulator import Simulator, exists


def next_of_kind(link: Link, kind: str, timeout_s: float):
    """The next link event of this kind ("up", "down", ...), skipping others; None when none comes in time."""
    ev = link.next_event(timeout_s)
    while ev is not None and ev.kind != kind:
        ev = link.next_event(timeout_s)
    return ev


def kinds(frames):
    """Message ids of received frames."""
    return [f.msg_id for f in frames]


def test_hello_on_open_and_greet_acked():
    peer = FirmwarePeer()
    link = Link(peer.path)
    try:
        hello = link.open()
        assert hello.schema_hash == P.SCHEMA_HASH and link.up
        assert P.HelloReq.ID not in kinds(peer.received), "the boot HELLO was used: no request, no fixed sleep"
        link.greet(3, P.Gesture.DEFAULT, P.Q15_FALLBACK, P.Q15_FALLBACK, P.Tone.NORMAL)
        assert peer.greets_run == [P.Greet(3, 0, P.Q15_FALLBACK, P.Q15_FALLBACK, 0)]
        ev = None
        while ev is None or ev.kind != "event":
            ev = link.next_event(2.0)
            assert ev is not None
        assert ev.board_event.event == P.EventKind.GESTURE_STARTED
    finally:
        link.close()
        peer.unplug()


def test_no_reset_on_open_sends_hello_req():
    peer = FirmwarePeer(hello_on_open=False)
    link = Link(peer.path)
    try:
        link.open()
        assert P.HelloReq.ID in kinds(peer.received)
    finally:
        link.close()
        peer.unplug()


def test_schema_mismatch_is_refused_naming_both_hashes():
    peer = FirmwarePeer(schema_hash=0xDEADBEEF)
    link = Link(peer.path, reconnect=False)
    with pytest.raises(SchemaMismatch, match=rf"firmware 0xDEADBEEF, host 0x{P.SCHEMA_HASH:08X}"):
        link.open()
    assert not link.up
    link.close()
    peer.unplug()


def test_silent_port_times_out_with_a_clear_message():
    master, slave = os.openpty()
    path = os.ttyname(slave)
    link = Link(path, hello_wait_ms=400, reconnect=False)
    with pytest.raises(PortDown, match=f"{path}: not a SEAGR board: no HELLO within 400 ms") as err:
        link.open()
    assert err.value.kind == "not_seagr"
    link.close()
    os.close(master)
    os.close(slave)
    with pytest.raises(PortDown, match="/dev/does-not-exist: no such port: is the board plugged in") as err:
        Link("/dev/does-not-exist", reconnect=False).open()
    assert err.value.kind == "missing"


def test_port_problems_are_said_in_our_words_never_pyserials(tmp_path):
    not_a_port = tmp_path / "a-file"
    not_a_port.write_bytes(b"")
    with pytest.raises(PortDown) as err:
        Link(str(not_a_port), reconnect=False).open()
    assert str(err.value) == f"{not_a_port}: cannot open: not a serial port (it takes no serial settings: a file, or another kind of device)"
    assert "configure port" not in str(err.value) and "Errno" not in str(err.value)
    from seagr.board.ports import in_words
    import serial
    raw = serial.SerialException("device reports readiness to read but returned no data (device disconnected or "
                                 "multiple access on port?)")
    assert in_words(raw) == "the device went away (unplugged, or the simulator ended)"
    assert in_words(OSError(5, "Input/output error")) == "the device went away (unplugged, or the simulator ended)"
    assert in_words(serial.SerialException(13, "could not open port /dev/x: [Errno 13] Permission denied")) == "permission denied"


def test_lost_greet_is_retransmitted_with_the_same_seq_and_run_once():
    peer = FirmwarePeer(drop_first=2)
    link = Link(peer.path)
    try:
        link.open()
        link.greet(1, P.Gesture.DEFAULT, P.Q15_ONE, P.Q15_ONE, P.Tone.NORMAL)
        greets = [f for f in peer.received if f.msg_id == P.Greet.ID]
        assert len(greets) == 3 and len({f.seq for f in greets}) == 1
        assert len(peer.greets_run) == 1
        assert link.stats.retransmits == 2
    finally:
        link.close()
        peer.unplug()


def test_unanswered_command_reports_link_down():
    peer = FirmwarePeer(drop_first=100)
    link = Link(peer.path, reconnect=False)
    try:
        link.open()
        with pytest.raises(LinkDown, match=f"after {P.RETRIES + 1} tries"):
            link.greet(1, 0, P.Q15_ONE, P.Q15_ONE, 0)
        assert not link.up
    finally:
        link.close()
        peer.unplug()


def test_nack_is_a_typed_error():
    peer = FirmwarePeer(greet_nack=P.NackReason.WRONG_STATE)
    link = Link(peer.path)
    try:
        link.open()
        with pytest.raises(NackError) as err:
            link.greet(1, 0, P.Q15_ONE, P.Q15_ONE, 0)
        assert err.value.reason == P.NackReason.WRONG_STATE
        assert "wrong_state: not allowed in the gate's current state" in str(err.value)
        assert link.up
    finally:
        link.close()
        peer.unplug()


def test_heartbeats_status_and_config():
    peer = FirmwarePeer()
    link = Link(peer.path)
    try:
        link.open()
        assert wait_until(lambda: kinds(peer.received).count(P.Heartbeat.ID) >= 3, 2.0)
        status = link.status()
        assert status.flags & P.StatusFlag.HOST_ONLINE
        assert link.config_get(P.ConfigKey.D_MIN_MM) == P.CONFIG_SPECS[P.ConfigKey.D_MIN_MM].default
        assert link.config_set(P.ConfigKey.D_MIN_MM, 0, 600) == 600
        assert link.config_get(P.ConfigKey.D_MIN_MM) == 600
    finally:
        link.close()
        peer.unplug()


def test_reconnects_after_an_unplug(tmp_path):
    port = tmp_path / "ttySEAGR"  # like /dev/serial/by-id/...: a stable name for a changing device
    peer = FirmwarePeer()
    port.symlink_to(peer.path)
    link = Link(str(port))
    try:
        link.open()
        peer.unplug()
        ev = next_of_kind(link, "down", 2.0)
        assert ev is not None and ev.kind == "down"
        with pytest.raises(LinkDown):
            link.greet(1, 0, P.Q15_ONE, P.Q15_ONE, 0)
        peer = FirmwarePeer()
        port.unlink()
        port.symlink_to(peer.path)
        ev = next_of_kind(link, "up", 3.0)
        assert ev is not None and ev.kind == "up" and link.up
        link.greet(2, 0, P.Q15_ONE, P.Q15_ONE, 0)
        assert len(peer.greets_run) == 1 and link.stats.reconnects == 1
    finally:
        link.close()
        peer.unplug()


# --- against the real firmware core (build/native/seagr-fwsim) over its pty -------------------------

needs_fwsim = pytest.mark.skipif(not exists("native"), reason="build/native/seagr-fwsim is not built (make sim)")


@needs_fwsim
def test_fwsim_hello_on_open_and_greet_only_when_engaged():
    with Simulator("native") as sim:
        link = Link(sim.pty, reconnect=False)
        try:
            hello = link.open()
            assert hello.capabilities & P.Capability.SIMULATOR
            assert link.stats.hello_reqs == 0, "the boot HELLO came without a HELLO_REQ"
            with pytest.raises(NackError) as err:
                link.greet(1, 0, P.Q15_ONE, P.Q15_ONE, 0)
            assert err.value.reason == P.NackReason.WRONG_STATE
            with pytest.raises(NackError) as err:
                link.greet(200, 0, P.Q15_ONE, P.Q15_ONE, 0)
            assert err.value.reason == P.NackReason.BAD_CULTURE
            with pytest.raises(NackError) as err:
                link.config_set(P.ConfigKey.D_MIN_MM, 0, 9999)
            assert err.value.reason == P.NackReason.BAD_VALUE
            # a visitor inside the zone at boot is not greeted until they leave: first the board sees them far away
            sim.send("distance 3500")
            assert wait_until(lambda: abs(link.status().distance_mm - 3500) <= 100, 5.0), "the board saw the visitor far away"
            sim.send("distance 1500")
            ev = link.next_event(3.0)
            while ev is not None and not (ev.kind == "event" and ev.board_event.event == P.EventKind.ZONE_ENTERED):
                ev = link.next_event(3.0)
            assert ev is not None, "zone entered"
            link.greet(3, 0, P.Q15_FALLBACK, P.Q15_FALLBACK, 0)
            ev = link.next_event(1.0)
            while ev is not None and not (ev.kind == "event" and ev.board_event.event == P.EventKind.GESTURE_STARTED):
                ev = link.next_event(1.0)
            assert ev is not None and ev.board_event.detail == P.Gesture.HANDSHAKE
            # heartbeats keep the firmware's host_online flag up for well over host_lost_ms
            time.sleep(1.5)
            st = link.status()
            assert st.flags & P.StatusFlag.HOST_ONLINE and st.greetings == 1 and st.fallbacks == 0
        finally:
            link.close()


@needs_fwsim
def test_fwsim_without_reset_on_open_answers_hello_req_and_duplicates_are_not_rerun():
    with Simulator("native", reset_on_open=False) as sim:
        link = Link(sim.pty, reconnect=False)
        try:
            link.open()
            assert link.stats.hello_reqs >= 1, "HELLO_REQ was sent"
            before = link.status().duplicates
            # a lost ACK, as the firmware sees it: the same frame (seq and msg_id) twice
            wire = frame.encode_message(P.ConfigSet(P.ConfigKey.DWELL_MS, 0, 320), 77)
            link.send_raw(wire)
            link.send_raw(wire)
            assert wait_until(lambda: link.status().duplicates == before + 1, 3.0), "the second copy counted as a duplicate"
            assert link.config_get(P.ConfigKey.DWELL_MS) == 320
        finally:
            link.close()


@needs_fwsim
def test_fwsim_reconnects_after_the_board_is_unplugged(tmp_path):
    port = tmp_path / "ttyACM-seagr"
    sim = Simulator("native")
    port.symlink_to(sim.pty)
    link = Link(str(port))
    try:
        link.open()
        sim.stop()
        ev = next_of_kind(link, "down", 3.0)
        assert ev is not None and ev.kind == "down"
        sim = Simulator("native")
        port.unlink()
        port.symlink_to(sim.pty)
        ev = next_of_kind(link, "up", 4.0)
        assert ev is not None and link.up
        assert wait_until(lambda: link.status().flags & P.StatusFlag.HOST_ONLINE, 3.0), "the board sees its host again"
        assert link.stats.reconnects == 1
    finally:
        link.close()
        sim.stop()


def test_a_silent_board_takes_the_link_down():
    peer = FirmwarePeer()
    link = Link(peer.path, reconnect=False)
    try:
        link.open()
        peer.freeze()
        t0 = time.monotonic()
        ev = next_of_kind(link, "down", 3.0)
        assert ev is not None and ev.kind == "down"
        assert time.monotonic() - t0 < P.HOST_LOST_MS / 1000 + 1.0
        assert "unanswered" in ev.reason or "nothing from the firmware" in ev.reason
    finally:
        link.close()
        peer.unplug()


def test_line_noise_is_counted_and_the_link_keeps_working():
    import random
    rng = random.Random(6)
    peer = FirmwarePeer()
    link = Link(peer.path)
    try:
        link.open()
        good = frame.encode_message(P.Event(P.EventKind.SENSOR_OK, 0, 0, 0, 1), 200)
        bad_crc = good[:-3] + bytes([good[-3] ^ 0x55]) + good[-2:]
        peer.garbage(bytes(rng.randrange(256) for _ in range(500)) + b"\x00" + bad_crc + b"\x01" * 80 + b"\x00")
        peer.garbage(frame.encode(0x7E, 1, b"\x01\x02"))  # an intact frame of an unknown message
        assert wait_until(lambda: link.stats.rx_errors["bad_message"] == 1, 3.0), "the noise has been read"
        link.greet(1, 0, P.Q15_ONE, P.Q15_ONE, 0)
        assert link.up and len(peer.greets_run) == 1
        errors = link.stats.rx_errors
        assert errors["crc"] >= 1 and errors["oversize"] >= 1 and errors["bad_message"] == 1
    finally:
        link.close()
        peer.unplug()


def test_a_lost_board_is_said_and_so_is_its_return(tmp_path):
    port = tmp_path / "ttySEAGR"
    peer = FirmwarePeer()
    port.symlink_to(peer.path)
    link = Link(str(port), notice_ms=600)
    try:
        link.open()
        peer.unplug()
        port.unlink()  # as udev removes the by-id link (and the freed pty number may go to another program)
        ev = next_of_kind(link, "down", 2.0)
        assert ev is not None and ev.reason.startswith("board lost, reconnecting... (")
        ev = next_of_kind(link, "down", 2.0)
        assert ev is not None and ev.reason.startswith("board still lost after "), "said again while it stays lost"
        assert f"{port}: no such port" in ev.reason
        peer = FirmwarePeer()
        port.symlink_to(peer.path)
        ev = next_of_kind(link, "up", 3.0)
        assert ev is not None and ev.reason.startswith("board back after ") and " s (HELLO after " in ev.reason
        back_s = float(ev.reason.split()[3])
        assert back_s >= 0.6, "counted from the loss"
    finally:
        link.close()
        peer.unplug()


def test_a_board_back_with_another_schema_is_retried_and_refused_loudly(tmp_path, monkeypatch):
    import seagr.board.link as link_module
    monkeypatch.setattr(link_module, "MISMATCH_RETRY_MS", 300)
    port = tmp_path / "ttySEAGR"
    peer = FirmwarePeer()
    port.symlink_to(peer.path)
    link = Link(str(port), notice_ms=1000)
    try:
        link.open()
        peer.unplug()
        port.unlink()
        assert next_of_kind(link, "down", 2.0) is not None
        peer = FirmwarePeer(schema_hash=0xDEADBEEF)
        port.symlink_to(peer.path)
        refusals = []
        t0 = time.monotonic()
        while len(refusals) < 2 and time.monotonic() - t0 < 6.0:
            ev = next_of_kind(link, "down", 3.0)
            if ev is not None and ev.reason.startswith("REFUSED"):
                refusals.append((time.monotonic(), ev.reason))
        assert len(refusals) == 2, "the refusal is repeated while it lasts"
        assert "schema mismatch: firmware 0xDEADBEEF" in refusals[0][1] and "retrying every" in refusals[0][1]
        assert refusals[1][0] - refusals[0][0] >= 0.9, "not more often than notice_ms"
        tries = sum(1 for f in peer.received if f.msg_id == P.HelloReq.ID)
        assert tries >= 3, "reopened every MISMATCH_RETRY_MS"
        peer.unplug()
        port.unlink()
        peer = FirmwarePeer()
        port.symlink_to(peer.path)
        ev = next_of_kind(link, "up", 3.0)
        assert ev is not None and ev.reason.startswith("board back after ") and link.up
    finally:
        link.close()
        peer.unplug()


def test_a_busy_port_is_named_busy():
    peer = FirmwarePeer()
    first = Link(peer.path, reconnect=False)
    try:
        first.open()
        with pytest.raises(PortDown, match=f"{peer.path}: busy: another program has it open") as err:
            Link(peer.path, reconnect=False).open()
        assert err.value.kind == "busy" and f"pid {os.getpid()}" in str(err.value)
    finally:
        first.close()
        peer.unplug()


def test_a_call_from_another_thread_than_the_loops_fails():
    import asyncio
    from seagr.board.link import WrongThread
    peer = FirmwarePeer()
    link = Link(peer.path, reconnect=False)
    try:
        link.open()
        with pytest.raises(WrongThread, match="not from its loop's"):
            asyncio.run(link.link.status())  # this thread's own loop: not the link's
        with pytest.raises(WrongThread):
            link.link.send_raw(b"\x00")
        assert link.status().flags & P.StatusFlag.HOST_ONLINE, "its own loop still works"
    finally:
        link.close()
        peer.unplug()


def test_stop_goes_first_and_gives_up_a_command_the_board_does_not_answer():
    import asyncio
    import concurrent.futures
    from seagr.board.link import Superseded
    peer = FirmwarePeer(drop_first=100)  # GREETs go unanswered: the command in flight would take every retry
    link = Link(peer.path, reconnect=False)
    try:
        link.open()
        greet = asyncio.run_coroutine_threadsafe(link.link.greet(1, 0, P.Q15_ONE, P.Q15_ONE, 0), link._loop)
        assert wait_until(lambda: any(f.msg_id == P.Greet.ID for f in peer.received), 2.0), "the GREET is in flight"
        waiting = asyncio.run_coroutine_threadsafe(link.link.status(), link._loop)  # queued behind it
        t0 = time.monotonic()
        link.command(P.Stop())
        stop_ms = (time.monotonic() - t0) * 1000.0
        assert stop_ms < 50.0, f"STOP waited {stop_ms:.0f} ms behind an unanswered GREET"
        stops = [i for i, f in enumerate(peer.received) if f.msg_id == P.Stop.ID]
        status_reqs = [i for i, f in enumerate(peer.received) if f.msg_id == P.StatusReq.ID]
        assert stops and (not status_reqs or stops[0] < status_reqs[0]), "STOP went before the command already waiting"
        with pytest.raises(Superseded, match="GREET given up for a STOP"):
            greet.result(5.0)
        assert waiting.result(5.0).flags & P.StatusFlag.HOST_ONLINE, "the waiting command still went, after STOP"
        assert link.up
    except concurrent.futures.TimeoutError:
        raise AssertionError("a command did not end") from None
    finally:
        link.close()
        peer.unplug()
