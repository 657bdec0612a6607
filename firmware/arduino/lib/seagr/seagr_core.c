/* seagr_core.c: the firmware's behaviour: command dispatch, the proxemic gate, step-back, fallback and timers. */
#include "seagr_core.h"
#include "seagr_config.h"    /* seagr_config_t */
#include "seagr_cultures.h"  /* SEAGR_CULTURE_TABLE: culture -> gesture, G_base, T_base */
#include "seagr_estop.h"     /* seagr_estop_* */
#include "seagr_gate.h"      /* seagr_gate_go */
#include "seagr_gesture.h"   /* seagr_motion_* */
#include "seagr_hal.h"       /* hal_led */
#include "seagr_link.h"      /* seagr_link_* */
#include "seagr_protocol.h"  /* messages, enums */
#include "seagr_sonar.h"     /* seagr_sonar_* */
#include "seagr_store.h"     /* seagr_store_* */
#include "seagr_util.h"      /* seagr_reached, seagr_elapsed, seagr_sat_inc, SEAGR_ROM */

#define REBASE_AND_REST 1u      /* rest_pending: take the pose from the pulses, then glide to rest */
#define REBASE_ONLY 2u          /* rest_pending: take the pose from the pulses only (the next motion starts there) */
#define CLOSE_READINGS 2u       /* consecutive raw readings below d_min that mean too close */
#define BOOT_EMPTY_READINGS 3u  /* pings without a distance after boot (misses or nobody in range: a real HC-SR04's
                                 * absorbed echo is the out-of-range pulse) that mean nobody was inside */

uint16_t seagr_core_extra_capabilities;
void (*seagr_core_gate_hook)(uint8_t from, uint8_t to, uint32_t now_us);

static const seagr_culture_t CULTURES[SEAGR_CULTURE_COUNT] SEAGR_ROM = SEAGR_CULTURE_TABLE;

/* Everything the core remembers (static: no heap). The e-stop, the EEPROM store, the sonar, the
 * motion and the link each keep their state in their own struct, written only by their module. */
static struct core {
    seagr_config_t cfg;
    seagr_sonar_t sonar;
    seagr_motion_t motion;
    seagr_link_t link;
    seagr_estop_t estop;     /* the D7 loop and its latch (seagr_estop.c) */
    seagr_store_t store;     /* the EEPROM slot in force and a save being written (seagr_store.c) */
    uint8_t gate;            /* enum seagr_gate_state */
    uint8_t close_count;     /* consecutive raw readings below d_min */
    uint8_t visit;           /* the zone was entered and the visitor has not left */
    uint8_t greeted;         /* greetings started in this visit: 0, 1, 2 with its follow-up */
    uint8_t followup;        /* the visit's one follow-up GREET may come (its window runs from state_since_us) */
    uint8_t latched;         /* the host's STOP latch (RESUME clears it) */
    uint8_t resume_needed;   /* the e-stop released: stopped until RESUME, or with no host an empty zone for estop_auto_resume_ms */
    uint8_t empty;           /* every reading since empty_since_us said nobody within d_max (no fault, no host online) */
    uint8_t must_leave;      /* someone was inside at boot or at the e-stop's release: no greeting until they leave */
    uint8_t first_reading;   /* the first echo (or BOOT_EMPTY_READINGS without one) after boot decides whether someone was inside */
    uint8_t boot_misses;     /* pings without a distance since boot while first_reading */
    uint8_t host_online;
    uint8_t config_default;  /* running on defaults (not loaded from EEPROM) */
    uint8_t out;             /* nobody within d_max + hysteresis since out_since_us */
    uint8_t led;
    uint8_t rest_pending;    /* REBASE_AND_REST: the calibration changed, or a resume: glide to rest next tick; REBASE_ONLY: a resume near a visitor */
    uint16_t greetings;
    uint16_t fallbacks;
    uint16_t step_backs;
    uint16_t refused;
    uint16_t us_carry;       /* microseconds not yet counted in uptime_ms */
    uint32_t last_us;
    uint32_t uptime_ms;
    uint32_t led_ms;         /* uptime of the last LED update */
    uint32_t now_us;
    uint32_t state_since_us;
    uint32_t out_since_us;
    uint32_t empty_since_us;
    uint32_t last_host_us;
    uint32_t next_heartbeat_us;
} core;

/* Send an EVENT with the gate state, filtered distance and clock now. */
static void event(uint8_t kind, uint8_t detail)
{
    seagr_event_msg_t e = {kind, detail, core.gate, core.sonar.filtered_mm, core.uptime_ms};
    uint8_t p[SEAGR_MSG_EVENT_LEN];
    seagr_link_send(&core.link, SEAGR_MSG_EVENT, p, seagr_event_pack(&e, p));
}

/* Move the gate through the transition table; a refused move is counted and ignored. */
static void go(uint8_t to)
{
    uint8_t from = core.gate;
    if (!seagr_gate_go(&core.gate, to)) {
        seagr_sat_inc(&core.refused);
        return;
    }
    core.state_since_us = core.now_us;
    core.followup = 0;  /* the window lives in done only: the follow-up, a step-back, fault, STOP or the visit's end closes it */
    if (seagr_core_gate_hook) {
        seagr_core_gate_hook(from, to, core.now_us);
    }
}

/* Start a gesture at alpha = beta = 1 with its own defaults (rest, step back). */
static void start_plain(uint8_t gesture)
{
    seagr_motion_start(&core.motion, gesture, 0u, 0u, SEAGR_Q15_ONE, SEAGR_Q15_ONE, core.now_us);
}

/* Stop the running motion and go to `to`; reports GESTURE_ABORTED when a greeting was cut short. */
static void abort_to(uint8_t to)
{
    uint8_t was_state = core.gate;
    uint8_t gesture = seagr_motion_abort(&core.motion);
    go(to);
    if (was_state == SEAGR_GATE_STATE_GREETING && gesture != SEAGR_GESTURE_NONE) {
        event(SEAGR_EVENT_KIND_GESTURE_ABORTED, gesture);
    }
}

/* Too close: abort, lean back, drive the base back (when fitted), report. */
static void step_back(void)
{
    core.rest_pending = 0;  /* a calibration change's rest glide must not cancel the step-back */
    abort_to(SEAGR_GATE_STATE_TOO_CLOSE);
    start_plain(SEAGR_GESTURE_STEP_BACK);
    seagr_motion_base_back(&core.motion, &core.cfg, core.now_us);
    seagr_sat_inc(&core.step_backs);
    event(SEAGR_EVENT_KIND_TOO_CLOSE, 0u);
}

/* Start the visitor's greeting and report it. */
static void greet(uint8_t gesture, uint8_t amplitude_deg, uint16_t duration_ms, uint16_t alpha_q15, uint16_t beta_q15)
{
    core.rest_pending = 0;
    seagr_motion_start(&core.motion, gesture, amplitude_deg, duration_ms, alpha_q15, beta_q15, core.now_us);
    core.greeted = (uint8_t)(core.greeted + 1u);
    go(SEAGR_GATE_STATE_GREETING);
    event(SEAGR_EVENT_KIND_GESTURE_STARTED, gesture);
}

/* The offline fallback: g_neutral (nod, alpha = beta = 0.85). */
static void fallback(uint8_t why)
{
    seagr_culture_t c;
    seagr_rom_copy(&c, &CULTURES[SEAGR_CULTURE_NEUTRAL], sizeof c);
    seagr_sat_inc(&core.fallbacks);
    event(SEAGR_EVENT_KIND_FALLBACK_USED, why);
    greet(c.gesture, c.amplitude_deg, c.duration_ms, SEAGR_Q15_FALLBACK, SEAGR_Q15_FALLBACK);
}

/* Where the gate goes when a too-close, fault or STOP episode ends. */
static uint8_t settled_state(void)
{
    return core.greeted ? SEAGR_GATE_STATE_DONE : SEAGR_GATE_STATE_IDLE;
}

/* A latch holds the gate in stopped: the e-stop, the host's STOP, or the one a released e-stop leaves. */
static bool held(void)
{
    return core.estop.latched || core.latched || core.resume_needed;
}

/* Clear the STOP latches (RESUME, or the zone empty for estop_auto_resume_ms with no host): leave stopped for
 * where the gate would be and, from the next tick (its divisions get a tick of their own), glide from the held
 * pose to rest; a step-back only after fresh readings. With the last raw reading below d_min there is no glide
 * (it would move towards the visitor): the joints hold until the step-back those fresh readings start. */
static void resume(uint8_t why)
{
    bool near = core.close_count != 0u;
    core.latched = 0;
    core.resume_needed = 0;
    core.close_count = 0;
    if (core.gate == SEAGR_GATE_STATE_STOPPED) {
        go(settled_state());
    }
    core.rest_pending = near ? REBASE_ONLY : REBASE_AND_REST;
    event(SEAGR_EVENT_KIND_RESUMED, why);
}

/* The zone watch for the auto resume: empty while every reading says nobody within d_max, the sonar is not
 * in fault and no host is online; after estop_auto_resume_ms of it a released e-stop resumes by itself. */
static void watch_empty(seagr_sonar_result_t r)
{
    bool empty = core.empty;
    if (r.flags & SEAGR_SONAR_READING) {
        empty = (r.flags & SEAGR_SONAR_NOBODY) || r.raw_mm > core.cfg.d_max_mm;
    }
    if (core.sonar.fault != SEAGR_SONAR_OK || core.host_online) {
        empty = false;
    }
    if (empty && !core.empty) {
        core.empty_since_us = core.now_us;
    }
    core.empty = empty;
    if (core.resume_needed && !core.latched && !core.estop.latched && empty &&
        seagr_elapsed(core.now_us, core.empty_since_us) >= SEAGR_ESTOP_AUTO_RESUME_MS * 1000ul) {
        resume(SEAGR_RESUME_REASON_AUTO);
    }
}

/* True while the visit's follow-up GREET may come: its first greeting ended with gesture_done, the gate has stayed in
 * done since, every filtered reading since had the visitor within d_max + hysteresis (gate_step), and followup_ms
 * (the value in force now; 0: none) has not passed since that gesture_done. */
static bool followup_open(void)
{
    return core.followup && seagr_elapsed(core.now_us, core.state_since_us) < (uint32_t)core.cfg.followup_ms * 1000u;
}

/* The gate: a latch first, then too close, then sensor fault, then the visit's end, then the state's own rule. */
static void gate_step(seagr_sonar_result_t r)
{
    const seagr_config_t *cfg = &core.cfg;
    uint32_t now = core.now_us;
    if (r.flags & SEAGR_SONAR_READING) {
        bool close = r.raw_mm != 0u && r.raw_mm < cfg->d_min_mm;
        core.close_count = close ? (uint8_t)(core.close_count < 255u ? core.close_count + 1u : 255u) : 0u;
    }
    uint16_t d_mm = core.sonar.filtered_mm;
    bool out = d_mm == 0u || d_mm > (uint32_t)cfg->d_max_mm + cfg->hysteresis_mm;
    if (out && !core.out) {
        core.out_since_us = now;
    }
    core.out = out;
    core.followup = (uint8_t)(followup_open() && !out);  /* closed for good once a leave begins or the window passes */
    bool left = out && seagr_elapsed(now, core.out_since_us) >= (uint32_t)cfg->leave_ms * 1000u;
    if (core.first_reading && (r.flags & SEAGR_SONAR_READING) && r.raw_mm == 0u) {
        if (++core.boot_misses >= BOOT_EMPTY_READINGS) {
            core.first_reading = 0;  /* no distance (a miss or nobody in range), ping after ping: nobody was inside */
            core.must_leave = 0;
        }
    } else if (core.first_reading && (r.flags & SEAGR_SONAR_READING)) {
        core.first_reading = 0;  /* the first echo: beyond d_max + hysteresis, nobody was inside at boot */
        if (r.raw_mm > (uint32_t)cfg->d_max_mm + cfg->hysteresis_mm) {
            core.must_leave = 0;
        }
    } else if (core.first_reading && core.uptime_ms >= SEAGR_BOOT_LOOK_MS) {
        core.first_reading = 0;  /* no reading at all (a faulty sonar): nobody was seen inside */
        core.must_leave = 0;
    }
    if (left) {
        core.must_leave = 0;
    }
    if (held()) {
        watch_empty(r);
        return;  /* the e-stop and STOP outrank everything: no step-back, no greeting, nothing moves */
    }
    core.empty = 0;
    bool fault = core.sonar.fault != SEAGR_SONAR_OK;
    if (fault) {
        core.close_count = 0; /* readings before a fault are no evidence (else too close <-> fault every tick) */
    }
    uint8_t s = core.gate;

    if (s != SEAGR_GATE_STATE_TOO_CLOSE && core.close_count >= CLOSE_READINGS) {
        step_back();
        return;
    }
    if (fault && s != SEAGR_GATE_STATE_FAULT && s != SEAGR_GATE_STATE_STOPPED) {
        abort_to(SEAGR_GATE_STATE_FAULT);
        start_plain(SEAGR_GESTURE_REST);
        seagr_motion_base_stop(&core.motion, cfg);
        return;
    }
    if (core.visit && left && s != SEAGR_GATE_STATE_GREETING && s != SEAGR_GATE_STATE_TOO_CLOSE) {
        core.visit = 0;
        core.greeted = 0;
        if (s == SEAGR_GATE_STATE_ENGAGED || s == SEAGR_GATE_STATE_DONE) {
            go(SEAGR_GATE_STATE_IDLE);
        }
        event(SEAGR_EVENT_KIND_ZONE_LEFT, 0u);
        return;
    }
    switch (s) {
    case SEAGR_GATE_STATE_TOO_CLOSE:
        /* clear once beyond d_min + hysteresis, or with no distance for leave_ms (stepped out of the beam: a few
         * absorbed pings of a visitor still close must not end it) */
        if (core.close_count == 0u && (d_mm == 0u ? left : d_mm > (uint32_t)cfg->d_min_mm + cfg->hysteresis_mm)) {
            start_plain(SEAGR_GESTURE_REST);
            seagr_motion_base_stop(&core.motion, cfg);
            go(settled_state());
            event(SEAGR_EVENT_KIND_CLEAR, 0u);
        }
        break;
    case SEAGR_GATE_STATE_FAULT:
        if (!fault) {
            go(settled_state());
        }
        break;
    case SEAGR_GATE_STATE_IDLE:
        if (!core.must_leave && d_mm >= cfg->d_min_mm && d_mm <= cfg->d_max_mm) {
            go(SEAGR_GATE_STATE_ENTERING);
        }
        break;
    case SEAGR_GATE_STATE_ENTERING:
        if (d_mm < cfg->d_min_mm || d_mm > cfg->d_max_mm) {  /* the dwell counts only inside [d_min, d_max] */
            go(SEAGR_GATE_STATE_IDLE);
        } else if (seagr_elapsed(now, core.state_since_us) >= (uint32_t)cfg->dwell_ms * 1000u) {
            core.visit = 1;
            go(SEAGR_GATE_STATE_ENGAGED);
            event(SEAGR_EVENT_KIND_ZONE_ENTERED, 0u);
        }
        break;
    case SEAGR_GATE_STATE_ENGAGED:
        if (!core.host_online) {
            fallback(SEAGR_FALLBACK_REASON_NO_HOST);
        } else if (seagr_elapsed(now, core.state_since_us) >= (uint32_t)cfg->host_timeout_ms * 1000u) {
            fallback(SEAGR_FALLBACK_REASON_TIMEOUT);
        }
        break;
    default:
        break;
    }
}

/* Send HELLO. */
static void send_hello(void)
{
    uint16_t caps = (uint16_t)(SEAGR_CAPABILITY_EEPROM_CONFIG | seagr_core_extra_capabilities |
                               (core.cfg.base_fitted ? SEAGR_CAPABILITY_BASE_DRIVE : 0u));
    seagr_hello_msg_t h = {SEAGR_PROTO_VERSION, SEAGR_SCHEMA_HASH, SEAGR_FW_VERSION, caps, SEAGR_CULTURE_COUNT};
    uint8_t p[SEAGR_MSG_HELLO_LEN];
    seagr_link_send(&core.link, SEAGR_MSG_HELLO, p, seagr_hello_pack(&h, p));
}

/* Send STATUS. */
static void send_status(void)
{
    const seagr_link_t *l = &core.link;
    uint8_t flags = (uint8_t)((core.host_online ? SEAGR_STATUS_FLAG_HOST_ONLINE : 0u) |
                              (core.latched ? SEAGR_STATUS_FLAG_LATCHED : 0u) |
                              (core.sonar.fault ? SEAGR_STATUS_FLAG_SENSOR_FAULT : 0u) |
                              (core.config_default ? SEAGR_STATUS_FLAG_CONFIG_DEFAULT : 0u) |
                              (core.estop.latched ? SEAGR_STATUS_FLAG_ESTOP_OPEN : 0u) |
                              (core.resume_needed ? SEAGR_STATUS_FLAG_RESUME_NEEDED : 0u) |
                              (core.estop.wiring ? SEAGR_STATUS_FLAG_ESTOP_WIRING : 0u));
    seagr_status_msg_t st = {core.gate, flags, core.sonar.filtered_mm, core.uptime_ms,
                             l->rx_crc_errors, l->rx_cobs_errors, l->rx_oversize, l->rx_short,
                             l->nacks_sent, l->duplicates, core.sonar.timeouts, core.sonar.stuck,
                             core.greetings, core.fallbacks, core.step_backs, l->tx_dropped};
    uint8_t p[SEAGR_MSG_STATUS_LEN];
    seagr_link_send(&core.link, SEAGR_MSG_STATUS, p, seagr_status_pack(&st, p));
}

/* Stop every motion where it is (every joint holds its pulse, the base stops) and go to stopped: the e-stop and STOP alike. */
static void hold_all(void)
{
    core.rest_pending = 0;
    if (core.gate != SEAGR_GATE_STATE_STOPPED) {
        abort_to(SEAGR_GATE_STATE_STOPPED);
    }
    seagr_motion_hold(&core.motion, &core.cfg);
}

/* The e-stop latched (seagr_estop.c): hold everything, report. */
static void estop_tripped(void)
{
    hold_all();
    event(SEAGR_EVENT_KIND_ESTOP_OPEN, 0u);
    event(SEAGR_EVENT_KIND_STOPPED, SEAGR_STOP_REASON_ESTOP);
}

/* The e-stop released (its loop stayed closed for estop_release_ms): the gate stays stopped under the latch a
 * release leaves (resume_needed): RESUME clears it, or with no host the zone empty for estop_auto_resume_ms.
 * Nothing moves until then; a visitor too close gets the step-back only after fresh readings, and a visitor
 * inside, or one whose visit has not ended (out for less than leave_ms), must leave and come back first. */
static void estop_released(void)
{
    core.close_count = 0;  /* too close needs fresh readings */
    core.must_leave = (uint8_t)(core.must_leave | !core.out | core.visit);
    core.resume_needed = 1;
    core.empty = 0;  /* the empty zone is timed from the release */
    seagr_motion_rebase(&core.motion, &core.cfg);  /* the next motion starts from the held pose */
    event(SEAGR_EVENT_KIND_ESTOP_RELEASED, 0u);
}

/* When a command may run: one rule per row of HANDLERS, enforced by dispatch alone (handlers never check
 * STOP, the e-stop or a save), in this order, the first that fails naming the NACK: a save writing
 * (wrong_state), the e-stop loop open (stopped), STOP or the latch a released e-stop leaves (stopped),
 * the e-stop (stopped), the gate's state (wrong_state). PROTOCOL.md "When a command may run" has the table. */
#define RUN_WHILE_SAVING 0x01u   /* also while CONFIG_SAVE writes */
#define RUN_WHILE_STOPPED 0x02u  /* also while the host's STOP latch (or a released e-stop's) holds */
#define RUN_WHILE_ESTOP 0x04u    /* also while the e-stop is latched */
#define RUN_LOOP_CLOSED 0x08u    /* only while the e-stop loop reads closed (debounced or not) */
#define ANSWER_LATE 0x10u        /* accepted, its answer waits for the work (CONFIG_SAVE: seagr_store_step) */
#define RUN_ANYTIME (RUN_WHILE_SAVING | RUN_WHILE_STOPPED | RUN_WHILE_ESTOP)

#define GATE_BIT(s) (uint8_t)(1u << SEAGR_GATE_STATE_##s)
#define IN_ANY_STATE 0xFFu
#define AT_REST (GATE_BIT(IDLE) | GATE_BIT(FAULT))  /* nobody engaged, nothing moving: where servos may be recalibrated */
SEAGR_STATIC_ASSERT(SEAGR_GATE_STATE_MAX < 8u, "a rule's gate states are one bit each in a uint8_t");

typedef struct {
    uint8_t flags;  /* RUN_*, ANSWER_LATE */
    uint8_t gates;  /* the gate states it may run in, one bit per enum seagr_gate_state */
} rule_t;

/* Why a command under this rule may not run now; 0 when it may. */
static uint8_t refusal(rule_t rule)
{
    if (core.store.saving && !(rule.flags & RUN_WHILE_SAVING)) {
        return SEAGR_NACK_REASON_WRONG_STATE;
    }
    if ((rule.flags & RUN_LOOP_CLOSED) && core.estop.open) {
        return SEAGR_NACK_REASON_STOPPED;
    }
    if (((core.latched || core.resume_needed) && !(rule.flags & RUN_WHILE_STOPPED)) ||
        (core.estop.latched && !(rule.flags & RUN_WHILE_ESTOP))) {
        return SEAGR_NACK_REASON_STOPPED;
    }
    if (!(((unsigned)rule.gates >> core.gate) & 1u)) {
        return SEAGR_NACK_REASON_WRONG_STATE;
    }
    return 0u;
}

/* GREET's fields, in the order of their NACK reasons (its state comes after: the rule, narrowed to engaged unless
 * the visit's follow-up may come now). */
static uint8_t check_greet(const seagr_frame_t *f, rule_t *rule)
{
    if (!followup_open()) {
        rule->gates = GATE_BIT(ENGAGED);
    }
    seagr_greet_msg_t g;
    if (!seagr_greet_unpack(f->payload, f->len, &g)) {
        return SEAGR_NACK_REASON_BAD_LENGTH;
    }
    if (g.culture_id >= SEAGR_CULTURE_COUNT) {
        return SEAGR_NACK_REASON_BAD_CULTURE;
    }
    if (!seagr_gesture_greet_allowed(g.gesture)) {
        return SEAGR_NACK_REASON_BAD_GESTURE;
    }
    if (g.alpha_q15 == 0u || g.alpha_q15 > SEAGR_Q15_ONE) {
        return SEAGR_NACK_REASON_BAD_ALPHA;
    }
    if (g.beta_q15 == 0u || g.beta_q15 > SEAGR_Q15_ONE) {
        return SEAGR_NACK_REASON_BAD_BETA;
    }
    return g.tone > SEAGR_TONE_MAX ? (uint8_t)SEAGR_NACK_REASON_BAD_TONE : 0u;
}

/* GREET: start the culture's gesture (or the one named) and report it. */
static void on_greet(const seagr_frame_t *f)
{
    seagr_greet_msg_t g;
    if (!seagr_greet_unpack(f->payload, f->len, &g)) {
        return;
    }
    seagr_culture_t c;
    seagr_rom_copy(&c, &CULTURES[g.culture_id], sizeof c);
    uint8_t gesture = g.gesture == SEAGR_GESTURE_DEFAULT ? c.gesture : g.gesture;
    uint8_t amplitude_deg = c.amplitude_deg;
    uint16_t duration_ms = c.duration_ms;
    if (gesture != c.gesture) {
        seagr_gesture_defaults(gesture, &amplitude_deg, &duration_ms);
    }
    seagr_sat_inc(&core.greetings);
    greet(gesture, amplitude_deg, duration_ms, g.alpha_q15, g.beta_q15);
}

/* STOP: every motion stops where it is (gesture and step-back alike), every joint holds, latch. A second STOP
 * changes nothing. */
static void on_stop(const seagr_frame_t *f)
{
    (void)f;
    if (core.latched) {
        return;
    }
    core.latched = 1;
    hold_all();
    event(SEAGR_EVENT_KIND_STOPPED, SEAGR_STOP_REASON_HOST);
}

/* RESUME (the loop closed and the e-stop released: dispatch's rule): clear the host's latch and the one a released
 * e-stop leaves; with nothing latched it changes nothing. */
static void on_resume(const seagr_frame_t *f)
{
    (void)f;
    if (core.latched || core.resume_needed) {
        resume(SEAGR_RESUME_REASON_HOST);
    }
}

/* True for the keys whose change moves the servos: the calibration and base_fitted. */
static bool moves_servos(uint8_t key)
{
    return seagr_config_key_per_servo(key) || key == SEAGR_CONFIG_KEY_BASE_FITTED;
}

/* CONFIG_SET's key, index and value (bad_key, bad_value), then the rule for that key: a change that moves
 * the servos, or of the slew limit (never under a running motion), only at rest and not under STOP or
 * the e-stop; turning the e-stop loop off also only while the loop reads closed (it can never release an
 * e-stop). Turning it on only adds a stop; the other keys may change at any time. */
static uint8_t check_config_set(const seagr_frame_t *f, rule_t *rule)
{
    seagr_config_set_msg_t c;
    if (!seagr_config_set_unpack(f->payload, f->len, &c)) {
        return SEAGR_NACK_REASON_BAD_LENGTH;
    }
    uint8_t reason = seagr_config_check(&core.cfg, c.key, c.index, c.value);
    if (reason == 0u && (moves_servos(c.key) || c.key == SEAGR_CONFIG_KEY_SLEW_US_PER_PERIOD)) {
        *rule = (rule_t){RUN_WHILE_SAVING, AT_REST};
    } else if (reason == 0u && c.key == SEAGR_CONFIG_KEY_ESTOP_ENABLED && c.value == 0 && core.cfg.estop_enabled) {
        *rule = (rule_t){RUN_WHILE_SAVING | RUN_LOOP_CLOSED, AT_REST};
    }
    return reason;
}

/* Send CONFIG for one key (known to be valid). */
static void send_config(uint8_t key, uint8_t index)
{
    seagr_config_msg_t c = {key, index, 0};
    if (seagr_config_get(&core.cfg, key, index, &c.value) != 0u) {
        return;
    }
    uint8_t p[SEAGR_MSG_CONFIG_LEN];
    seagr_link_send(&core.link, SEAGR_MSG_CONFIG, p, seagr_config_pack(&c, p));
}

/* CONFIG_SET: one value (checked), reported back; calibration changes move the servos to their changed rest pose. */
static void on_config_set(const seagr_frame_t *f)
{
    seagr_config_set_msg_t c;
    if (!seagr_config_set_unpack(f->payload, f->len, &c) || seagr_config_set(&core.cfg, c.key, c.index, c.value) != 0u) {
        return;
    }
    send_config(c.key, c.index);
    if (moves_servos(c.key)) {
        core.rest_pending = REBASE_AND_REST;
    }
}

/* CONFIG_GET's key and index (bad_key). */
static uint8_t check_config_get(const seagr_frame_t *f, rule_t *rule)
{
    (void)rule;
    seagr_config_get_msg_t g;
    int16_t value = 0;
    if (!seagr_config_get_unpack(f->payload, f->len, &g)) {
        return SEAGR_NACK_REASON_BAD_LENGTH;
    }
    return seagr_config_get(&core.cfg, g.key, g.index, &value);
}

/* CONFIG_GET: the value. */
static void on_config_get(const seagr_frame_t *f)
{
    seagr_config_get_msg_t g;
    if (seagr_config_get_unpack(f->payload, f->len, &g)) {
        send_config(g.key, g.index);
    }
}

/* CONFIG_SAVE: start writing the image; the answer comes when it is written and verified (seagr_store_step). */
static void on_config_save(const seagr_frame_t *f)
{
    (void)f;
    seagr_store_begin(&core.store, &core.cfg);
}

/* CONFIG_DEFAULTS (not while a save writes: RAM and EEPROM would disagree about config_default). */
static void on_config_defaults(const seagr_frame_t *f)
{
    (void)f;
    seagr_config_defaults(&core.cfg);
    core.config_default = 1;
    core.rest_pending = REBASE_AND_REST;
}

/* HELLO_REQ: a host (re)connects: forget the last sequence numbers and say who we are. */
static void on_hello_req(const seagr_frame_t *f)
{
    (void)f;
    seagr_link_forget(&core.link);
    send_hello();
}

/* STATUS_REQ: the status. */
static void on_status_req(const seagr_frame_t *f)
{
    (void)f;
    send_status();
}

/* What the host may send (in flash): when it may run, what its payload must hold, and what it does.
 * Dispatch answers (ACK, or NACK with the first reason) before the command runs, so every answer
 * precedes the reports its command causes. A HEARTBEAT does nothing but count (seagr_core_tick). */
typedef struct {
    uint8_t msg_id;
    rule_t rule;
    uint8_t (*check)(const seagr_frame_t *f, rule_t *rule);  /* NULL: nothing to check; may narrow *rule */
    void (*run)(const seagr_frame_t *f);                     /* NULL: nothing to do */
} handler_t;

static const handler_t HANDLERS[] SEAGR_ROM = {
    {SEAGR_MSG_HELLO_REQ, {RUN_ANYTIME, IN_ANY_STATE}, NULL, on_hello_req},
    {SEAGR_MSG_HEARTBEAT, {RUN_ANYTIME, IN_ANY_STATE}, NULL, NULL},
    /* done: only the visit's one follow-up, within followup_ms of its first greeting's gesture_done (check_greet) */
    {SEAGR_MSG_GREET, {RUN_WHILE_SAVING, GATE_BIT(ENGAGED) | GATE_BIT(DONE)}, check_greet, on_greet},
    {SEAGR_MSG_STATUS_REQ, {RUN_ANYTIME, IN_ANY_STATE}, NULL, on_status_req},
    {SEAGR_MSG_CONFIG_GET, {RUN_ANYTIME, IN_ANY_STATE}, check_config_get, on_config_get},
    {SEAGR_MSG_CONFIG_SET, {RUN_ANYTIME, IN_ANY_STATE}, check_config_set, on_config_set},
    /* under STOP or the e-stop the gate is stopped: not at rest, so this rule refuses it (wrong_state) */
    {SEAGR_MSG_CONFIG_SAVE, {RUN_WHILE_STOPPED | RUN_WHILE_ESTOP | ANSWER_LATE, AT_REST}, NULL, on_config_save},
    {SEAGR_MSG_CONFIG_DEFAULTS, {0u, AT_REST}, NULL, on_config_defaults},
    {SEAGR_MSG_STOP, {RUN_ANYTIME, IN_ANY_STATE}, NULL, on_stop},
    {SEAGR_MSG_RESUME, {RUN_WHILE_SAVING | RUN_WHILE_STOPPED | RUN_LOOP_CLOSED, IN_ANY_STATE}, NULL, on_resume},
};

/* Validate the frame in core.link.frame (duplicate, known, from the host, its length), then its payload and
 * its row's rule; answer, and run it when accepted. */
static void dispatch(void)
{
    seagr_link_t *l = &core.link;
    const seagr_frame_t *f = &l->frame;
    int16_t expected = seagr_msg_payload_len(f->msg_id);
    if (f->msg_id != SEAGR_MSG_HELLO_REQ && seagr_link_duplicate(l)) {
        return;
    }
    if (expected < 0 || !seagr_msg_from_host(f->msg_id)) {
        seagr_link_answer(l, SEAGR_NACK_REASON_UNKNOWN_MSG);
        return;
    }
    if (f->len != (uint8_t)expected) {
        seagr_link_answer(l, SEAGR_NACK_REASON_BAD_LENGTH);
        return;
    }
    for (uint8_t i = 0; i < sizeof HANDLERS / sizeof HANDLERS[0]; i++) {
        uint8_t msg_id;
        seagr_rom_copy(&msg_id, &HANDLERS[i].msg_id, 1u);  /* the row's id only, until it is the one */
        if (msg_id != f->msg_id) {
            continue;
        }
        handler_t h;
        seagr_rom_copy(&h, &HANDLERS[i], sizeof h);
        uint8_t reason = h.check ? h.check(f, &h.rule) : 0u;
        if (reason == 0u) {
            reason = refusal(h.rule);
        }
        seagr_link_answer(l, reason != 0u ? reason : (h.rule.flags & ANSWER_LATE) ? SEAGR_ANSWER_PENDING : 0u);
        if (reason == 0u && h.run) {
            h.run(f);
        }
        return;
    }
    seagr_link_answer(l, SEAGR_NACK_REASON_UNKNOWN_MSG);
}

/* Host liveness (lost after host_lost_ms of silence) and our own heartbeat. */
static void link_timers(void)
{
    uint32_t now = core.now_us;
    if (core.host_online && seagr_elapsed(now, core.last_host_us) >= SEAGR_HOST_LOST_MS * 1000ul) {
        core.host_online = 0;
        event(SEAGR_EVENT_KIND_HOST_LOST, 0u);
    }
    if (seagr_reached(now, core.next_heartbeat_us)) {
        core.next_heartbeat_us += SEAGR_HEARTBEAT_MS * 1000ul;
        if (!seagr_reached(core.next_heartbeat_us, now)) {
            core.next_heartbeat_us = now + SEAGR_HEARTBEAT_MS * 1000ul;
        }
        seagr_heartbeat_msg_t h = {core.uptime_ms};
        uint8_t p[SEAGR_MSG_HEARTBEAT_LEN];
        seagr_link_send(&core.link, SEAGR_MSG_HEARTBEAT, p, seagr_heartbeat_pack(&h, p));
    }
}

/* Status LED: e-stop 10 Hz, e-stop wiring a double blink every second, fault 5 Hz, stopped 2 Hz, host offline 1 Hz,
 * someone engaged steady, idle a blip every 2 s. Evaluated every 10 ms only (its divisions are slow on the AVR). */
static void led_step(void)
{
    uint32_t t = core.uptime_ms;
    if ((uint32_t)(t - core.led_ms) < 10u) {
        return;
    }
    core.led_ms = t;
    uint8_t g = core.gate;
    bool on;
    if (core.estop.latched) {
        on = (t / 50u) & 1u;  /* e-stop: 10 Hz */
    } else if (core.estop.wiring) {
        uint16_t phase = (uint16_t)(t % 1000u);
        on = phase < 100u || (phase >= 200u && phase < 300u);  /* two 100 ms blinks every second */
    } else if (g == SEAGR_GATE_STATE_FAULT) {
        on = (t / 100u) & 1u;
    } else if (g == SEAGR_GATE_STATE_STOPPED) {
        on = (t / 250u) & 1u;
    } else if (g == SEAGR_GATE_STATE_TOO_CLOSE || g == SEAGR_GATE_STATE_ENGAGED || g == SEAGR_GATE_STATE_GREETING ||
               g == SEAGR_GATE_STATE_ENTERING) {
        on = true;
    } else if (!core.host_online) {
        on = (t / 500u) & 1u;
    } else {
        on = t % 2000u < 50u;
    }
    if (on != core.led) {
        core.led = on;
        hal_led(on);
    }
}

/* Reset every piece of state, load the configuration, put the servos at rest and send HELLO. */
void seagr_core_init(uint32_t now_us)
{
    core = (struct core){0};
    core.now_us = now_us;
    core.last_us = now_us;
    core.state_since_us = now_us;
    core.next_heartbeat_us = now_us + SEAGR_HEARTBEAT_MS * 1000ul;
    seagr_link_init(&core.link);
    core.config_default = !seagr_store_load(&core.store, &core.cfg);
    core.must_leave = 1;     /* until the first ping shows nobody inside, or whoever is there leaves */
    core.first_reading = 1;
    seagr_estop_init(&core.estop, now_us);
    seagr_motion_init(&core.motion, &core.cfg, now_us);
    seagr_sonar_init(&core.sonar, now_us);
    hal_led(false);
    send_hello();
    if (core.config_default) {
        event(SEAGR_EVENT_KIND_CONFIG_DEFAULTS, 0u);
    }
}

/* Advance the core to now_us: serial bytes, pings, gate, gestures, EEPROM and link timers. */
void seagr_core_tick(uint32_t now_us)
{
    uint32_t delta_us = seagr_elapsed(now_us, core.last_us);
    uint32_t tick_us = delta_us;
    core.last_us = now_us;
    core.now_us = now_us;
    if (delta_us >= 60000u) {
        core.uptime_ms += delta_us / 1000u; /* a long gap: divide once (a 32-bit division is slow on the AVR) */
        delta_us %= 1000u;
    }
    core.us_carry = (uint16_t)(core.us_carry + delta_us);
    while (core.us_carry >= 1000u) {
        core.us_carry = (uint16_t)(core.us_carry - 1000u);
        core.uptime_ms++;
    }
    seagr_link_flush(&core.link);
    /* At most one command per tick, and no pose written in a tick that dispatched one or started a motion:
     * each tick stays well under 1 ms on the AVR (the pose or the next command waits one short tick). */
    uint8_t budget = SEAGR_LINK_RX_BYTES_PER_TICK;
    bool busy = false;
    if (core.rest_pending) {
        /* The tick after a calibration change or a resume: its divisions get a tick of their own, before any command.
         * The glide to rest starts only where nothing else moves the robot (never over a step-back). */
        bool glide = core.rest_pending == REBASE_AND_REST;
        core.rest_pending = 0;
        busy = true;
        seagr_motion_rebase(&core.motion, &core.cfg);
        uint8_t g = core.gate;
        if (glide && (g == SEAGR_GATE_STATE_IDLE || g == SEAGR_GATE_STATE_ENTERING || g == SEAGR_GATE_STATE_FAULT ||
            g == SEAGR_GATE_STATE_DONE)) {
            start_plain(SEAGR_GESTURE_REST);
            seagr_motion_base_stop(&core.motion, &core.cfg);
        }
    } else if (seagr_link_poll(&core.link, &budget)) {
        bool was_online = core.host_online;
        dispatch();
        busy = true;
        core.host_online = 1;
        core.last_host_us = now_us;
        if (!was_online) {
            event(SEAGR_EVENT_KIND_HOST_FOUND, 0u);
        }
    }
    seagr_sonar_result_t r = seagr_sonar_tick(&core.sonar, now_us);
    uint8_t before = core.gate;
    uint8_t estop = seagr_estop_step(&core.estop, core.cfg.estop_enabled, now_us, tick_us);
    if (estop == SEAGR_ESTOP_TRIPPED) {
        estop_tripped();
    } else if (estop == SEAGR_ESTOP_RELEASED) {
        estop_released();
    } else if (estop == SEAGR_ESTOP_WIRING) {
        event(SEAGR_EVENT_KIND_ESTOP_WIRING, 0u);
    }
    busy = busy || estop == SEAGR_ESTOP_TRIPPED || estop == SEAGR_ESTOP_RELEASED;
    gate_step(r);
    busy = busy || core.gate != before;
    if (r.flags & SEAGR_SONAR_FAULT_RAISED) {
        event(SEAGR_EVENT_KIND_SENSOR_FAULT, core.sonar.fault);
    }
    if (r.flags & SEAGR_SONAR_RECOVERED) {
        event(SEAGR_EVENT_KIND_SENSOR_OK, 0u);
    }
    uint8_t finished = busy ? SEAGR_GESTURE_NONE : seagr_motion_tick(&core.motion, &core.cfg, now_us);
    if (finished != SEAGR_GESTURE_NONE && core.gate == SEAGR_GATE_STATE_GREETING) {
        go(SEAGR_GATE_STATE_DONE);
        core.followup = (uint8_t)(core.greeted == 1u && !core.out);  /* the first greeting's end opens the window */
        event(SEAGR_EVENT_KIND_GESTURE_DONE, finished);
    }
    uint8_t saved;
    if (seagr_store_step(&core.store, &saved)) {
        if (saved == 0u) {
            core.config_default = 0;
        }
        seagr_link_answer_late(&core.link, saved);
    }
    link_timers();
    led_step();
}

/* The gate's state now. */
uint8_t seagr_core_gate_state(void)
{
    return core.gate;
}

/* Transitions the core attempted that the gate table refused (must stay 0). */
uint16_t seagr_core_refused_transitions(void)
{
    return core.refused;
}
