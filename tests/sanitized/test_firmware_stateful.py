"""Hypothesis stateful test: random frames, garbage, time, distance walks, faults and resets into the ASan/UBSan-built firmware simulator, checking INVARIANTS.md 6-15 and 18 (the follow-up GREET) after every step."""
from __future__ import annotations

import os
import random

from fwsim import ALLOWED, CONFIG_IMAGE_BYTES, FAULT_NONE, FAULT_STUCK, FRAME_US, Sim
from hypothesis import HealthCheck, Phase, settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, initialize, invariant, precondition, rule

from seagr import _protocol as P
from seagr.board.frame import Decoder, Frame, encode, encode_message

K = P.ConfigKey
E = P.EventKind
G = P.GateState
SERVO_KEYS = {K.SERVO_MIN_US, K.SERVO_MAX_US, K.SERVO_NEUTRAL_US, K.SERVO_DIRECTION, K.SERVO_US_PER_10DEG}
MOTION_KEYS = SERVO_KEYS | {K.BASE_FITTED}
MOTION_WINDOW_US = 3_000_000   # longest motion one cause can start: a 2 s gesture ending at rest, or 0.8 s of base drive
CAL_SLACK_US = 45_000           # a calibration change reaches the pulses within a servo frame or two
STEP_MS = 10                    # the collector's slice: time stamps are late by at most this
GREETING_MAX_US = 2_100_000     # the longest gesture (T_base 2 s at beta 1) and a frame
MIN_STEPS = 2000                # make test runs at least this many stateful steps
STEPS = {"rules": 0, "follow-ups": 0, "follow-ups foreseen: ack": 0, "follow-ups foreseen: nack": 0}
SURELY_OUT_US = 250_000         # beyond d_max + hysteresis (or nobody) this long: >= 6 pings, the filtered reading is out
MARGIN_MM = 50                  # how far inside (or beyond) a limit the visitor must be for the model to be sure


def default_config() -> dict[tuple[int, int], int]:
    cfg = {}
    for key, spec in P.CONFIG_SPECS.items():
        cfg.update({(key, ch): v for ch, v in enumerate(spec.default)} if spec.per_servo else {(key, 0): spec.default})
    return cfg


def limits(cfg: dict) -> dict[int, tuple[int, int, bool]]:
    return {ch: (cfg[(K.SERVO_MIN_US, ch)], cfg[(K.SERVO_MAX_US, ch)], bool(cfg[(K.BASE_FITTED, 0)])) for ch in range(6)}


seqs = st.integers(0, 255)
q15 = st.one_of(st.just(P.Q15_ONE), st.just(P.Q15_FALLBACK), st.integers(1, 32768), st.integers(0, 40000))
greets = st.builds(P.Greet, culture_id=st.integers(0, 12), gesture=st.integers(0, 10), alpha_q15=q15,
                   beta_q15=q15, tone=st.integers(0, 2))
valid_greets = st.builds(P.Greet, culture_id=st.integers(0, len(P.CULTURES) - 1), gesture=st.integers(0, 7),
                         alpha_q15=st.integers(1, 32768), beta_q15=st.integers(1, 32768), tone=st.integers(0, 1))
config_values = st.one_of(st.integers(-300, 5000), st.sampled_from([-1, 0, 1, 111, 600, 800, 1500, 2200, 2500, 2600]))
commands = st.one_of(
    greets, valid_greets, valid_greets,
    st.builds(P.Heartbeat, st.integers(0, 2**32 - 1)),
    st.just(P.HelloReq()), st.just(P.StatusReq()), st.just(P.Stop()), st.just(P.Stop()), st.just(P.Resume()),
    st.just(P.ConfigDefaults()), st.just(P.ConfigSave()),
    st.builds(P.ConfigGet, st.integers(0, max(P.ConfigKey) + 1), st.integers(0, 7)),
    st.builds(P.ConfigSet, st.integers(0, max(P.ConfigKey) + 1), st.integers(0, 7), config_values),
)
followup_waits = st.one_of(st.integers(0, 300), st.integers(0, 300), st.integers(0, 3000),
                           st.just(P.CONFIG_SPECS[K.FOLLOWUP_MS].default + 200))  # within, around and after the window
distances = st.one_of(st.sampled_from([0, 150, 300, 450, 520, 700, 1500, 1500, 2450, 2600, 2700, 3500, 5000]),
                      st.integers(0, 4500))


class FirmwareMachine(RuleBasedStateMachine):
    """The host and the world around one simulated board, with a model of what the board must do."""

    @initialize()
    def power_on(self) -> None:
        self.sim = Sim(sanitized=True)
        self.cfg = default_config()
        # the two EEPROM slots as the model sees them: (config saved there, bits flipped since), and the one in force
        self.slots: list[tuple[dict | None, set]] = [(None, set()), (None, set())]
        self.active = 0
        self.save_snapshots: dict[int, dict] = {}
        self.save_seqs: set[int] = set()
        self.cal_history: list[tuple[int, dict]] = [(0, limits(self.cfg))]
        self.causes: list[int] = [0]
        self.boot_us = 0
        self.ref = Decoder()
        self.intact: list[tuple[int, int]] = []      # intact host frames except CONFIG_SAVE, in order
        self.answers: list[tuple[int, int, int]] = []  # (seq, msg_id, reason) except for CONFIG_SAVE
        self.save_answers: list[tuple[int, int]] = []
        self.last_cmd: tuple[bytes, int, int] | None = None  # wire, seq, msg_id of the last intact command
        self.frames_seen = 0
        self.servo_seen = 0
        self.trans_seen = 0
        self.gate = G.IDLE
        self.greetings_this_visit = 0
        self.visit_greetings = 0  # transitions to greeting since the gate was last idle (a visit's greetings)
        self.window_since: int | None = None  # when the visit's first greeting ended with gesture_done, while in done
        self.followup_history: list[tuple[int, int]] = [(0, self.cfg[(K.FOLLOWUP_MS, 0)])]
        self.walk_until_us = 0
        self.far_from: int | None = None  # since when the visitor is surely beyond d_max + hysteresis (or gone)
        self.last_surely_out_us = -1  # the last sample at which the filtered reading surely said "leaving"
        self.last_not_inside_us = 0  # the last sample at which the visitor was not surely inside the zone
        self.latched = False  # the firmware's STOP latch, followed from its events
        self.resume_needed = False  # the latch a released e-stop leaves (RESUME or the auto resume clears it)
        self.held_since_us = 0  # when the latest hold (STOP or e-stop) began
        self.loop_changes: list[tuple[int, bool]] = [(0, False)]  # (sim us, open): the e-stop loop as this test set it
        self.estop = False      # the firmware's e-stop latch, followed from its events
        self.estop_since_us = 0
        self.slew_history: list[tuple[int, int]] = [(0, self.cfg[(K.SLEW_US_PER_PERIOD, 0)])]
        self.last_pulse: dict[int, int] = {}
        self.below_since_us: int | None = None
        self.fault = FAULT_NONE
        self.expect_boot_hello = True
        self.settle(5)

    # --- sending ----------------------------------------------------------------------------
    def deliver(self, wire: bytes) -> None:
        """Send bytes, record which intact frames they hold, and let them arrive (paced: no receive overrun)."""
        for item in self.ref.feed(wire):
            if isinstance(item, Frame):
                if item.msg_id == P.ConfigSave.ID:
                    self.save_seqs.add(item.seq)
                    self.save_snapshots.setdefault(item.seq, dict(self.cfg))
                else:
                    self.intact.append((item.seq, item.msg_id))
                self.last_cmd = (encode(item.msg_id, item.seq, item.payload), item.seq, item.msg_id)
        self.sim.feed(wire)
        self.settle(len(wire) * 0.087 + 12)

    @rule(msg=commands, seq=seqs)
    def send_command(self, msg, seq):
        start = len(self.answers)
        self.deliver(encode_message(msg, seq))
        answer = self.answers[start:start + 1]
        if isinstance(msg, P.ConfigSet) and answer and answer[0][2] != 0 and (msg.key, msg.index) in self.cfg:
            # invariant 12: a refused CONFIG_SET changed nothing (digest compares the CONFIG with the model)
            self.deliver(encode_message(P.ConfigGet(msg.key, msg.index), (seq + 1) & 0xFF))

    @rule(steps=st.lists(st.tuples(distances, st.integers(50, 2500), st.booleans()), min_size=2, max_size=5))
    def visitor_episode(self, steps):
        """A visitor's path: a few positions held for a while, with or without the host's heartbeats."""
        for mm, ms, heartbeat in steps:
            self.place(mm)
            self.advance(ms, heartbeat)

    @rule(msg=st.builds(P.Greet, culture_id=st.integers(0, len(P.CULTURES) - 1), gesture=st.integers(0, 7),
                        alpha_q15=st.one_of(st.integers(1, 3000), st.integers(1, 32768)),
                        beta_q15=st.one_of(st.integers(1, 3000), st.integers(1, 32768)), tone=st.integers(0, 1)),
          seq=seqs, mm=st.integers(600, 2400), hold_ms=st.integers(0, 2500))
    def visitor_greeted(self, msg, seq, mm, hold_ms):
        """A visitor steps into the zone with the host online; once engaged, the host's GREET; then time passes."""
        self.place(mm)
        for _ in range(20):
            if self.gate == G.ENGAGED:
                break
            self.advance(100, True)
        self.deliver(encode_message(msg, seq))
        self.advance(hold_ms, True)

    @rule(msg_id=st.integers(0, 255), seq=seqs, payload=st.binary(max_size=12))
    def send_any_frame(self, msg_id, seq, payload):
        self.deliver(encode(msg_id, seq, payload))

    @rule(junk=st.binary(min_size=1, max_size=90))
    def send_garbage(self, junk):
        self.deliver(junk + b"\x00")

    @rule(msg=commands, seq=seqs, where=st.integers(0, 200), bit=st.integers(0, 7))
    def send_damaged(self, msg, seq, where, bit):
        wire = bytearray(encode_message(msg, seq))
        i = where % (len(wire) - 1)
        wire[i] ^= 1 << bit
        self.deliver(bytes(wire) + b"\x00")

    @precondition(lambda self: self.last_cmd is not None and self.last_cmd[2] not in (P.HelloReq.ID, P.ConfigSave.ID))
    @rule()
    def resend_last(self):
        """A retransmission: same seq and msg_id as the last command. Same answer, nothing re-run (invariant 7)."""
        wire, seq, msg_id = self.last_cmd
        first = [a for a in self.answers if a[:2] == (seq, msg_id)][-1]
        start = len(self.sim.frames)
        self.deliver(wire)
        got = [r.msg for r in self.sim.frames[start:]]
        # a CONFIG_SAVE is answered when its write is verified, which may fall into this window
        answers = [m for m in got if isinstance(m, (P.Ack, P.Nack)) and m.acked_msg != P.ConfigSave.ID]
        assert answers and (answers[0].acked_seq, answers[0].acked_msg) == (seq, msg_id)
        assert getattr(answers[0], "reason", 0) == first[2], "a duplicate got a different answer"
        assert not [m for m in got if isinstance(m, (P.Hello, P.Status, P.Config))], "a duplicate was re-run"
        started = [m for m in got if isinstance(m, P.Event) and m.event == E.GESTURE_STARTED]
        fallbacks = [m for m in got if isinstance(m, P.Event) and m.event == E.FALLBACK_USED]
        assert len(started) <= len(fallbacks), "a duplicate GREET started a gesture"

    @precondition(lambda self: self.gate == G.DONE)
    @rule(msg=valid_greets, seq=seqs, wait_ms=followup_waits)
    def followup_greet(self, msg, seq, wait_ms):
        """The host's follow-up GREET some time after the visit's greeting (the second turn)."""
        self.advance(wait_ms, True)
        self.send_followup(msg, seq)

    @rule(first=valid_greets, second=valid_greets, seq=seqs, mm=st.integers(700, 2300), wait_ms=followup_waits,
          between=st.sampled_from(["nothing", "nothing", "too close", "stop", "leaving", "sonar fault"]))
    def second_turn(self, first, second, seq, mm, wait_ms, between):
        """A visitor steps in and stays; the host greets, and after the greeting's gesture_done answers their reply,
        sometimes after an episode that closes the follow-up's window (a step-back, STOP, a leave begun, a fault)."""
        self.sonar_fault(FAULT_NONE)  # the sonar works (again), the host has released its STOP, the last visitor left
        if self.latched or self.resume_needed:
            self.deliver(encode_message(P.Resume(), (seq + 4) & 0xFF))
        self.place(3500)
        self.advance(min(self.cfg[(K.LEAVE_MS, 0)], 3000) + 300, True)
        self.visitor_greeted(first, seq, mm, 0)
        for _ in range(25):
            if self.gate != G.GREETING:
                break
            self.advance(100, True)
        if between == "too close":
            self.place(300)
            self.advance(300, True)
        elif between == "stop":
            self.deliver(encode_message(P.Stop(), (seq + 2) & 0xFF))
            self.deliver(encode_message(P.Resume(), (seq + 3) & 0xFF))
        elif between == "leaving":
            self.place(3500)
            self.advance(400, True)
        elif between == "sonar fault":
            self.sonar_fault(FAULT_STUCK)
            self.advance(200, True)
            self.sonar_fault(FAULT_NONE)
        self.place(mm)
        self.advance(wait_ms, True)
        self.send_followup(second, (seq + 1) & 0xFF)

    def send_followup(self, msg: P.Greet, seq: int) -> None:
        """Send a valid GREET; where the model is sure, ACK while the follow-up's window is open and NACK
        wrong_state once it has closed (invariant 18)."""
        if self.last_cmd is not None and self.last_cmd[1:] == (seq, P.Greet.ID):
            seq = (seq + 1) & 0xFF  # not a retransmission
        expected = self.followup_expected()
        start = len(self.answers)
        self.deliver(encode_message(msg, seq))
        got = [a[2] for a in self.answers[start:] if a[:2] == (seq, P.Greet.ID)]
        if expected is not None:
            STEPS["follow-ups foreseen: ack" if expected == 0 else "follow-ups foreseen: nack"] += 1
            assert got == [expected], f"follow-up GREET answered {got}, the model expected {expected}"

    def followup_expected(self) -> int | None:
        """What a valid GREET sent now gets, where the model is sure: 0 (ACK) or wrong_state; None where unsure."""
        if self.gate != G.DONE or self.held() or self.loop_open or self.fault != FAULT_NONE:
            return None
        now, since = self.sim.now_us, self.window_since
        if since is None or now - since >= self.cfg[(K.FOLLOWUP_MS, 0)] * 1000 or self.last_surely_out_us >= since:
            return P.NackReason.WRONG_STATE  # never opened, spent, left done, passed, or a leave began
        changed = [when for when, _ in self.followup_history if when >= since - CAL_SLACK_US]
        if changed or now - since + 5000 >= self.cfg[(K.FOLLOWUP_MS, 0)] * 1000 or now < self.walk_until_us or \
                self.last_not_inside_us >= since - SURELY_OUT_US:
            return None
        return 0

    def sample_visitor(self) -> None:
        """Where the visitor is, sampled every slice: surely inside [d_min, d_max + hysteresis], or surely beyond it
        (or gone) for long enough that the filtered reading says they are leaving."""
        d, now = self.sim.lib.sim_distance_mm(), self.sim.now_us
        reach = self.cfg[(K.D_MAX_MM, 0)] + self.cfg[(K.HYSTERESIS_MM, 0)]
        ok = self.fault == FAULT_NONE
        if not (ok and self.cfg[(K.D_MIN_MM, 0)] + MARGIN_MM <= d <= reach - MARGIN_MM):
            self.last_not_inside_us = now
        far = ok and (d <= 0 or d > reach + MARGIN_MM)
        self.far_from = (now if self.far_from is None else self.far_from) if far else None
        if far and now - self.far_from >= SURELY_OUT_US:
            self.last_surely_out_us = now

    # --- the world ---------------------------------------------------------------------------
    @rule(ms=st.one_of(st.integers(1, 120), st.integers(100, 3000)), heartbeat=st.booleans())
    def advance(self, ms, heartbeat):
        while ms > 0:
            if heartbeat:
                self.deliver(encode_message(P.Heartbeat(0), random.Random(ms).randrange(256)))
            step = min(ms, 200)
            self.settle(step)
            ms -= step

    def place(self, mm: float) -> None:
        """Put the visitor at mm (a walk in progress ends)."""
        self.sim.distance(mm)
        self.walk_until_us = 0

    @rule(mm=distances, duration_ms=st.integers(0, 3000))
    def walk(self, mm, duration_ms):
        self.sim.walk(mm, duration_ms)
        self.walk_until_us = self.sim.now_us + duration_ms * 1000

    @rule(mm=distances)
    def jump(self, mm):
        self.place(mm)

    @rule(ch=st.integers(0, 5), lo=st.integers(500, 1500), span=st.integers(1, 600), at=st.floats(0, 1),
          direction=st.sampled_from([1, -1]), us_per_10deg=st.integers(10, 250))
    def calibrate(self, ch, lo, span, at, direction, us_per_10deg):
        """A tight calibration (often narrower than the gestures' excursions) so the clamps matter."""
        hi = min(lo + span, 2500)
        for key, value in ((K.SERVO_MAX_US, 2500), (K.SERVO_MIN_US, lo), (K.SERVO_MAX_US, hi),
                           (K.SERVO_NEUTRAL_US, round(lo + (hi - lo) * at)), (K.SERVO_DIRECTION, direction),
                           (K.SERVO_US_PER_10DEG, us_per_10deg)):
            self.deliver(encode_message(P.ConfigSet(key, ch, value), random.Random(value).randrange(256)))

    @rule(open_ms=st.one_of(st.integers(1, 30), st.integers(30, 3000)), closed_ms=st.integers(0, 1500),
          enabled=st.sampled_from([1, 1, 1, 0]))
    def estop_episode(self, open_ms, closed_ms, enabled):
        """The e-stop loop opens for a while (sometimes shorter than its debounce), then closes again."""
        if not enabled:
            self.deliver(encode_message(P.ConfigSet(K.ESTOP_ENABLED, 0, 0), 77))
        self.set_loop(True)
        self.settle(open_ms)  # exactly open_ms (a heartbeat's delivery alone takes 13 ms)
        self.set_loop(False)
        self.advance(closed_ms, True)
        if not enabled:
            self.deliver(encode_message(P.ConfigSet(K.ESTOP_ENABLED, 0, 1), 78))

    @property
    def loop_open(self) -> bool:
        return self.loop_changes[-1][1]

    def set_loop(self, open_: bool) -> None:
        self.loop_changes.append((self.sim.now_us, open_))
        self.sim.estop(not open_)

    def loop_open_at(self, t_us: int) -> bool:
        """The loop as this test had set it at t_us (an event is read up to a slice after it happened)."""
        return next(open_ for since, open_ in reversed(self.loop_changes) if since <= t_us)

    @rule(slew=st.sampled_from([5, 20, 60, 150, 2000]))
    def set_slew(self, slew):
        self.deliver(encode_message(P.ConfigSet(K.SLEW_US_PER_PERIOD, 0, slew), slew & 0xFF))

    @rule(kind=st.sampled_from([0, 0, 0, 1, 2]))
    def sonar_fault(self, kind):
        self.fault = kind
        self.sim.fault(kind)

    def slot_valid(self, slot: int) -> bool:
        cfg, flips = self.slots[slot]
        return cfg is not None and not flips  # CRC-16 detects every 1-3 bit error in an image this size

    @rule(corrupt=st.booleans(), slot=st.integers(0, 1), where=st.integers(0, CONFIG_IMAGE_BYTES - 1),
          bit=st.integers(0, 7))
    def reset(self, corrupt, slot, where, bit):
        """Reset the board (as opening the port does), optionally with one bit of an EEPROM slot flipped."""
        self.settle_saves()
        if corrupt:
            addr = P.EEPROM_SLOTS[slot] + where
            self.sim.eeprom_poke(addr, self.sim.eeprom(addr) ^ (1 << bit))
            self.slots[slot][1].symmetric_difference_update({(where, bit)})
        self.settle(0)
        self.sim.reset()
        self.expect_boot_hello = True
        self.boot_us = self.sim.now_us
        self.causes.append(self.boot_us)
        self.ref = Decoder()
        self.last_cmd = None
        self.gate = G.IDLE
        self.greetings_this_visit = 0
        self.visit_greetings = 0
        self.window_since = None
        self.latched = False  # the firmware's STOP latch, followed from its events
        self.resume_needed = False
        self.estop = False
        self.last_pulse = {}  # the board stops every pulse at a reset: the first one after it is exempt
        self.below_since_us = None
        if not self.slot_valid(self.active) and self.slot_valid(self.active ^ 1):
            self.active ^= 1  # the newer image is damaged: the older one is in force
        expect_defaults = not self.slot_valid(self.active)
        if expect_defaults:
            self.active = 0  # with no valid slot the next save goes to slot 1
        self.cfg = default_config() if expect_defaults else dict(self.slots[self.active][0])
        self.cal_history.append((self.boot_us, limits(self.cfg)))
        self.slew_history.append((self.boot_us, self.cfg[(K.SLEW_US_PER_PERIOD, 0)]))
        self.followup_history.append((self.boot_us, self.cfg[(K.FOLLOWUP_MS, 0)]))
        start = len(self.sim.frames)
        self.settle(5)
        boot = [r.msg for r in self.sim.frames[start:]]
        assert isinstance(boot[0], P.Hello), boot
        defaults = any(isinstance(m, P.Event) and m.event == E.CONFIG_DEFAULTS for m in boot)
        if expect_defaults:
            assert defaults, "blank or corrupt EEPROM without CONFIG_DEFAULTS"  # invariant 12
        else:
            assert not defaults, "a good EEPROM image was not loaded"

    def settle_saves(self) -> None:
        """Wait until every CONFIG_SAVE has its answer (an EEPROM image takes up to 66 x 3.4 ms)."""
        for _ in range(60):
            if {s for s, _ in self.save_answers} >= self.pending_save_seqs():
                return
            self.settle(10)
        raise AssertionError("CONFIG_SAVE never answered")

    def pending_save_seqs(self) -> set[int]:
        return set(self.save_snapshots)

    # --- time and checks ----------------------------------------------------------------------
    def settle(self, ms: float) -> None:
        """Advance in slices, checking the too-close rule (invariant 10) and digesting the board's output."""
        remaining = ms
        while True:
            step = min(remaining, STEP_MS)
            if step > 0:
                self.sim.advance_ms(step)
            remaining -= step
            self.digest()
            self.sample_visitor()
            self.check_too_close()
            self.check_greeting_ends()
            if remaining <= 0:
                break

    def check_greeting_ends(self) -> None:
        """Liveness: a greeting lasts at most its T_base (<= 2 s) times beta (<= 1)."""
        if self.gate == G.GREETING:
            since = next(t for t, _, to in reversed(self.sim.transitions) if to == G.GREETING)
            assert self.sim.now_us - since <= GREETING_MAX_US, "stuck in greeting"

    def check_too_close(self) -> None:
        d_mm = self.sim.lib.sim_distance_mm()
        d_min = self.cfg[(K.D_MIN_MM, 0)]
        if self.fault == FAULT_NONE and 25 <= d_mm < d_min - 5 and not (self.loop_open or self.held()):
            if self.below_since_us is None:
                self.below_since_us = self.sim.now_us
            elif self.sim.now_us - self.below_since_us >= 100_000:
                assert self.sim.gate() == G.TOO_CLOSE, \
                    f"{d_mm:.0f} mm < d_min {d_min} for 100 ms, gate {G(self.sim.gate()).name}"
        else:
            self.below_since_us = None

    def held(self) -> bool:
        """A latch holds the robot: STOP, the e-stop, or the one a released e-stop leaves."""
        return self.latched or self.estop or self.resume_needed

    def event_us(self, m: P.Event) -> int:
        return self.boot_us + m.time_ms * 1000

    def digest(self) -> None:
        frames = self.sim.frames
        for i in range(self.frames_seen, len(frames)):
            r = frames[i]
            m = r.msg
            prev = frames[i - 1].msg if i > 0 else None
            if isinstance(m, (P.Ack, P.Nack)):
                reason = getattr(m, "reason", 0)
                if m.acked_msg == P.ConfigSave.ID:
                    self.save_answers.append((m.acked_seq, reason))
                    snap = self.save_snapshots.pop(m.acked_seq, None)
                    if reason == 0 and snap is not None:
                        self.active ^= 1  # a save writes the slot not in force, then puts it in force
                        self.slots[self.active] = (snap, set())
                else:
                    self.answers.append((m.acked_seq, m.acked_msg, reason))
                if reason == 0 and m.acked_msg == P.ConfigDefaults.ID:
                    self.cfg = default_config()
                    self.cal_history.append((r.t_us, limits(self.cfg)))
                    self.slew_history.append((r.t_us, self.cfg[(K.SLEW_US_PER_PERIOD, 0)]))
                    self.followup_history.append((r.t_us, self.cfg[(K.FOLLOWUP_MS, 0)]))
                    self.causes.append(r.t_us)
            elif isinstance(m, P.Hello):
                # invariant 6: a report comes right after the ACK of the command that asked for it
                if self.expect_boot_hello:
                    self.expect_boot_hello = False
                else:
                    assert isinstance(prev, P.Ack) and prev.acked_msg == P.HelloReq.ID, (prev, m)
            elif isinstance(m, P.Status):
                assert isinstance(prev, P.Ack) and prev.acked_msg == P.StatusReq.ID, (prev, m)
            elif isinstance(m, P.Config):
                assert isinstance(prev, P.Ack) and prev.acked_msg in (P.ConfigGet.ID, P.ConfigSet.ID), (prev, m)
                if prev.acked_msg == P.ConfigGet.ID:
                    assert self.cfg[(m.key, m.index)] == m.value, "configuration changed behind a NACK"  # inv. 12
                else:
                    self.cfg[(m.key, m.index)] = m.value
                    self.cal_history.append((r.t_us, limits(self.cfg)))
                    if m.key == K.SLEW_US_PER_PERIOD:
                        self.slew_history.append((r.t_us, m.value))
                    if m.key == K.FOLLOWUP_MS:
                        self.followup_history.append((r.t_us, m.value))
                    if m.key in MOTION_KEYS:
                        self.causes.append(r.t_us)
            elif isinstance(m, P.Event):
                if m.event in (E.GESTURE_STARTED, E.TOO_CLOSE, E.CLEAR, E.STOPPED, E.RESUMED, E.GESTURE_ABORTED,
                               E.SENSOR_FAULT):
                    self.causes.append(self.event_us(m))
                if m.event == E.ZONE_LEFT:
                    self.greetings_this_visit = 0
                elif m.event == E.FALLBACK_USED:
                    assert self.greetings_this_visit == 0, "a fallback after a greeting of the visit"  # invariant 18
                elif m.event == E.GESTURE_STARTED:
                    self.greetings_this_visit += 1
                    assert self.greetings_this_visit <= 2, "three greetings in one visit"  # invariants 11, 18
                    assert not self.latched, "a greeting started while STOP was latched"  # invariant 8
                    assert not self.estop, "a greeting started while the e-stop was latched"  # invariant 14
                    assert not self.resume_needed, "a greeting started before RESUME after an e-stop"  # invariant 14
                elif m.event == E.STOPPED:
                    if not self.held():
                        self.held_since_us = self.event_us(m)
                    self.latched = self.latched or m.detail == P.StopReason.HOST
                    assert m.gate_state == G.STOPPED  # invariant 15
                elif m.event == E.RESUMED:
                    assert not self.estop
                    self.latched = self.resume_needed = False
                elif m.event == E.ESTOP_OPEN:
                    assert not self.estop
                    if not self.held():
                        self.held_since_us = self.event_us(m)
                    self.estop, self.estop_since_us = True, self.event_us(m)
                    assert m.gate_state == G.STOPPED
                elif m.event == E.ESTOP_RELEASED:
                    assert self.estop and not (self.loop_open_at(self.event_us(m)) and self.cfg[(K.ESTOP_ENABLED, 0)])
                    self.estop = False
                    self.resume_needed = True
                    assert m.gate_state == G.STOPPED  # invariant 14: the release restarts nothing
                elif m.event == E.TOO_CLOSE and m.gate_state != G.TOO_CLOSE:
                    raise AssertionError(f"TOO_CLOSE event with gate {m.gate_state}")
                elif m.event == E.TOO_CLOSE:
                    assert not self.held(), "a step-back under STOP or the e-stop"  # invariants 14, 15
        self.frames_seen = len(frames)
        self.digest_transitions()
        self.digest_servos()

    def digest_transitions(self) -> None:
        trans = self.sim.transitions
        for i in range(self.trans_seen, len(trans)):
            t, frm, to = trans[i]
            assert frm == self.gate, (frm, self.gate)
            assert to in ALLOWED[frm], f"forbidden transition {G(frm).name} -> {G(to).name}"  # invariant 11
            if to in (G.GREETING, G.TOO_CLOSE, G.FAULT, G.STOPPED) or frm == G.TOO_CLOSE:
                self.causes.append(t)
            if (frm, to) == (G.DONE, G.GREETING):
                self.check_followup_started(t)
            if to == G.GREETING:
                self.visit_greetings += 1
            # the window opens when the visit's first greeting ends with gesture_done; any other move closes it
            self.window_since = t if (frm, to) == (G.GREETING, G.DONE) and self.visit_greetings == 1 else None
            if to == G.IDLE:
                self.visit_greetings = 0
            self.gate = to
        self.trans_seen = len(trans)

    def check_followup_started(self, t: int) -> None:
        """Invariant 18: a greeting from done is the visit's one follow-up, straight after its first greeting's
        gesture_done (nothing took the gate out of done since), within followup_ms, the visitor not leaving."""
        since = self.window_since
        assert since is not None and self.visit_greetings == 1, "a follow-up not straight after the visit's first greeting"
        values = [v for when, v in self.followup_history if since - CAL_SLACK_US <= when <= t]
        values += [v for when, v in self.followup_history if when < since - CAL_SLACK_US][-1:]
        assert t - since < max(values) * 1000, f"a follow-up {(t - since) / 1000:.1f} ms after gesture_done, followup_ms {values}"
        assert self.last_surely_out_us < since, "a follow-up after the visitor began to leave"
        STEPS["follow-ups"] += 1

    def digest_servos(self) -> None:
        events = self.sim.servo_events
        # a glide at the slew limit s covers the whole 500-2500 us range in 2000 / s frames: a cause's motion
        # may last that much longer than its gesture (the smallest slew in force lately; 12 s covers slew 5)
        since = self.sim.now_us - 12_000_000
        recent = [v for when, v in self.slew_history if when >= since] + \
            [v for when, v in self.slew_history if when < since][-1:]
        window_us = MOTION_WINDOW_US + 2000 // min(recent) * FRAME_US
        for i in range(self.servo_seen, len(events)):
            t, ch, us = events[i]
            # invariant 9: inside 500-2500 us and the calibration in force (allowing a frame for a change)
            cals = [c for when, c in self.cal_history if t - CAL_SLACK_US <= when <= t + STEP_MS * 1000]
            cals += [c for when, c in self.cal_history if when <= t - CAL_SLACK_US][-1:]
            if us == 0:
                assert ch == P.Servo.BASE and any(not c[ch][2] for c in cals), (t, ch, us)
            else:
                assert 500 <= us <= 2500, (t, ch, us)
                prev = self.last_pulse.get(ch)
                if not any(c[ch][0] <= us <= c[ch][1] for c in cals):
                    # outside the calibration in force only while gliding into it at the slew limit (invariant 9);
                    # within the slack of a change, either calibration may be the one the pulse was written under
                    gap = lambda c, v: max(c[0] - v, v - c[1], 0)  # noqa: E731
                    assert prev and any(gap(c[ch], us) < gap(c[ch], prev) for c in cals), (t, ch, us, prev, cals)
                if ch != P.Servo.BASE and prev:
                    # invariant 13: no joint's pulse moves more than the slew limit from one frame to the next
                    slews = [v for when, v in self.slew_history if t - CAL_SLACK_US <= when <= t + STEP_MS * 1000]
                    slews += [v for when, v in self.slew_history if when <= t - CAL_SLACK_US][-1:]
                    assert abs(us - prev) <= max(slews), (t, ch, prev, us, slews)
                if ch != P.Servo.BASE and self.held():
                    # invariants 14, 15: under the e-stop or STOP (and until RESUME after an e-stop) no joint moves
                    # (a frame already on its way excepted)
                    assert t <= self.held_since_us + 30_000, (t, ch, us, self.held_since_us)
            self.last_pulse[ch] = us
            # invariant 8: a servo moves only after a GREET, a fallback, a step-back or a return to rest
            assert any(c - 25_000 <= t <= c + window_us for c in self.causes[-64:]), \
                f"servo {ch} moved to {us} us at {t} us with no cause"
        self.servo_seen = len(events)

    @invariant()
    def every_intact_command_answered_once_in_order(self):
        STEPS["rules"] += 1
        # invariant 6 (CONFIG_SAVE is answered when its EEPROM write is verified; checked in teardown)
        assert self.answers == [(s, m, a[2]) for (s, m), a in zip(self.intact, self.answers)], "answer order"
        assert len(self.answers) == len(self.intact), (len(self.answers), len(self.intact))
        assert {s for s, _ in self.save_answers} <= self.save_seqs
        problems = self.sim.problems()
        assert problems == {k: 0 for k in problems}, problems

    def teardown(self):
        if not hasattr(self, "sim"):
            return
        self.settle_saves()
        assert {s for s, _ in self.save_answers} == self.save_seqs


NO_SHRINK = [Phase.explicit, Phase.reuse, Phase.generate]  # SEAGR_NOSHRINK=1: report failures unshrunk (debugging)
FirmwareMachine.TestCase.settings = settings(max_examples=80, stateful_step_count=60, deadline=None,
                                             suppress_health_check=[HealthCheck.too_slow],
                                             phases=NO_SHRINK if os.environ.get("SEAGR_NOSHRINK") else tuple(Phase))
test_firmware_stateful = FirmwareMachine.TestCase


def test_enough_stateful_steps_ran():
    """Runs after the machine (file order): the acceptance asks for >= 2,000 steps per make test."""
    assert STEPS["rules"] >= MIN_STEPS, STEPS
    assert STEPS["follow-ups"] and STEPS["follow-ups foreseen: ack"] and STEPS["follow-ups foreseen: nack"], STEPS
