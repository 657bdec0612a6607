/* seagr_core.c: the firmware's behaviour: command dispatch, the proxemic gate, step-back, fallback, EEPROM and timers. */
#include "seagr_core.h"
#include "seagr_config.h"    /* seagr_config_t, EEPROM image */
#include "seagr_cultures.h"  /* SEAGR_CULTURE_TABLE: culture -> gesture, G_base, T_base */
#include "seagr_gate.h"      /* seagr_gate_go */
#include "seagr_gesture.h"   /* seagr_motion_* */
#include "seagr_hal.h"       /* hal_eeprom_*, hal_led */
#include "seagr_link.h"      /* seagr_link_* */
#include "seagr_protocol.h"  /* messages, enums */
#include "seagr_sonar.h"     /* seagr_sonar_* */
#include "seagr_util.h"      /* seagr_reached, seagr_elapsed, seagr_sat_inc, SEAGR_ROM */

#define CLOSE_READINGS 2u       /* consecutive raw readings below d_min that mean too close */
#define BOOT_EMPTY_READINGS 3u  /* no-echo readings after boot that mean nobody was inside (one may be a missed echo) */

uint16_t seagr_core_extra_capabilities;
void (*seagr_core_gate_hook)(uint8_t from, uint8_t to, uint32_t now_us);

static const seagr_culture_t CULTURES[SEAGR_CULTURE_COUNT] SEAGR_ROM = SEAGR_CULTURE_TABLE;

/* Everything the core remembers (static: no heap). */
static struct core {
    seagr_config_t cfg;
    seagr_sonar_t sonar;
    seagr_motion_t motion;
    seagr_link_t link;
    uint8_t gate;            /* enum seagr_gate_state */
    uint8_t close_count;     /* consecutive raw readings below d_min */
    uint8_t visit;           /* the zone was entered and the visitor has not left */
    uint8_t greeted;         /* this visit had its greeting */
    uint8_t latched;         /* the host's STOP latch (RESUME clears it) */
    uint8_t estop;           /* e-stop latch: the loop opened and has not been closed for estop_release_ms */
    uint8_t estop_open;      /* the loop reads open now (before debouncing) */
    uint8_t must_leave;      /* someone was inside at boot or at the e-stop's release: no greeting until they leave */
    uint8_t first_reading;   /* the first echo (or BOOT_EMPTY_READINGS without one) after boot decides whether someone was inside */
    uint8_t boot_misses;     /* no-echo readings since boot while first_reading */
    uint8_t host_online;
    uint8_t config_default;  /* running on defaults (not loaded from EEPROM) */
    uint8_t out;             /* nobody within d_max + hysteresis since out_since_us */
    uint8_t led;
    uint8_t saving;          /* CONFIG_SAVE writing image[save_at...] */
    uint8_t rest_pending;    /* the calibration changed: glide to the changed rest pose next tick */
    uint8_t save_at;
    uint8_t slot;            /* EEPROM slot holding the configuration in force (or the one to keep) */
    uint8_t seq;             /* its sequence number */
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
    uint32_t last_host_us;
    uint32_t next_heartbeat_us;
    uint32_t estop_since_us; /* when the loop's raw reading last changed */
    uint32_t estop_open_us;  /* open time integrated: up while open, down at a quarter of the rate while closed */
    uint8_t image[SEAGR_CONFIG_IMAGE_BYTES];  /* EEPROM image being saved */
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
    core.greeted = 1;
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

/* The gate: too close first, then sensor fault, then the visit's end, then the state's own rule. */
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
    bool left = out && seagr_elapsed(now, core.out_since_us) >= (uint32_t)cfg->leave_ms * 1000u;
    if (core.first_reading && (r.flags & SEAGR_SONAR_READING) && r.raw_mm == 0u) {
        if (++core.boot_misses >= BOOT_EMPTY_READINGS) {
            core.first_reading = 0;  /* no echo, ping after ping: nobody was inside at boot */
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
    if (core.estop) {
        return;  /* the e-stop outranks everything: no step-back, no greeting, nothing moves */
    }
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
        if (core.close_count == 0u && d_mm > (uint32_t)cfg->d_min_mm + cfg->hysteresis_mm) {
            start_plain(SEAGR_GESTURE_REST);
            seagr_motion_base_stop(&core.motion, cfg);
            go(core.latched ? SEAGR_GATE_STATE_STOPPED : settled_state());
            event(SEAGR_EVENT_KIND_CLEAR, 0u);
        }
        break;
    case SEAGR_GATE_STATE_FAULT:
        if (!fault) {
            go(core.latched ? SEAGR_GATE_STATE_STOPPED : settled_state());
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
        if (core.latched) {
            go(SEAGR_GATE_STATE_STOPPED);  /* never greet while latched, however the gate got here */
        } else if (!core.host_online) {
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
                              (core.estop ? SEAGR_STATUS_FLAG_ESTOP_OPEN : 0u));
    seagr_status_msg_t st = {core.gate, flags, core.sonar.filtered_mm, core.uptime_ms,
                             l->rx_crc_errors, l->rx_cobs_errors, l->rx_oversize, l->rx_short,
                             l->nacks_sent, l->duplicates, core.sonar.timeouts, core.sonar.stuck,
                             core.greetings, core.fallbacks, core.step_backs, l->tx_dropped};
    uint8_t p[SEAGR_MSG_STATUS_LEN];
    seagr_link_send(&core.link, SEAGR_MSG_STATUS, p, seagr_status_pack(&st, p));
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

/* Why a command that moves servos (calibration, defaults) may not run now; 0 when it may. */
static uint8_t motion_config_refusal(void)
{
    if (core.latched || core.estop) {
        return SEAGR_NACK_REASON_STOPPED;
    }
    if (core.gate != SEAGR_GATE_STATE_IDLE && core.gate != SEAGR_GATE_STATE_FAULT) {
        return SEAGR_NACK_REASON_WRONG_STATE;
    }
    return 0u;
}

/* Why estop_enabled may not be turned off now; 0 when it may: never while the e-stop is tripped or its loop
 * reads open (that would release the e-stop with the loop still open), and only while idle or in fault.
 * Turning it on only adds a stop and is always accepted. */
static uint8_t estop_config_refusal(void)
{
    return core.estop_open ? (uint8_t)SEAGR_NACK_REASON_STOPPED : motion_config_refusal();
}

/* GREET: validate every field, then the state; ACK and start, or NACK with the first reason. */
static void on_greet(const seagr_frame_t *f)
{
    seagr_greet_msg_t msg;
    if (!seagr_greet_unpack(f->payload, f->len, &msg)) {
        return;
    }
    const seagr_greet_msg_t *g = &msg;
    uint8_t reason = 0;
    if (g->culture_id >= SEAGR_CULTURE_COUNT) {
        reason = SEAGR_NACK_REASON_BAD_CULTURE;
    } else if (!seagr_gesture_greet_allowed(g->gesture)) {
        reason = SEAGR_NACK_REASON_BAD_GESTURE;
    } else if (g->alpha_q15 == 0u || g->alpha_q15 > SEAGR_Q15_ONE) {
        reason = SEAGR_NACK_REASON_BAD_ALPHA;
    } else if (g->beta_q15 == 0u || g->beta_q15 > SEAGR_Q15_ONE) {
        reason = SEAGR_NACK_REASON_BAD_BETA;
    } else if (g->tone > SEAGR_TONE_MAX) {
        reason = SEAGR_NACK_REASON_BAD_TONE;
    } else if (core.latched || core.estop) {
        reason = SEAGR_NACK_REASON_STOPPED;
    } else if (core.gate != SEAGR_GATE_STATE_ENGAGED) {
        reason = SEAGR_NACK_REASON_WRONG_STATE;
    }
    seagr_link_answer(&core.link, reason);
    if (reason) {
        return;
    }
    seagr_culture_t c;
    seagr_rom_copy(&c, &CULTURES[g->culture_id], sizeof c);
    uint8_t gesture = g->gesture == SEAGR_GESTURE_DEFAULT ? c.gesture : g->gesture;
    uint8_t amplitude_deg = c.amplitude_deg;
    uint16_t duration_ms = c.duration_ms;
    if (gesture != c.gesture) {
        seagr_gesture_defaults(gesture, &amplitude_deg, &duration_ms);
    }
    seagr_sat_inc(&core.greetings);
    greet(gesture, amplitude_deg, duration_ms, g->alpha_q15, g->beta_q15);
}

/* STOP: abort, rest and latch (a running step-back keeps going; under the e-stop nothing moves). */
static void on_stop(const seagr_frame_t *f)
{
    (void)f;
    seagr_link_answer(&core.link, 0u);
    if (core.latched) {
        return;
    }
    core.latched = 1;
    if (core.gate != SEAGR_GATE_STATE_TOO_CLOSE && !core.estop) {
        core.rest_pending = 0;
        abort_to(SEAGR_GATE_STATE_STOPPED);
        start_plain(SEAGR_GESTURE_REST);
        seagr_motion_base_stop(&core.motion, &core.cfg);
    }
    event(SEAGR_EVENT_KIND_STOPPED, SEAGR_STOP_REASON_HOST);
}

/* RESUME: clear the host's latch (the e-stop's stays until its loop is closed). */
static void on_resume(const seagr_frame_t *f)
{
    (void)f;
    seagr_link_answer(&core.link, 0u);
    if (!core.latched) {
        return;
    }
    core.latched = 0;
    if (core.gate == SEAGR_GATE_STATE_STOPPED && !core.estop) {
        go(settled_state());
    }
    event(SEAGR_EVENT_KIND_RESUMED, 0u);
}

/* The loop opened: latch, stop the motion where it is (every joint holds its pulse) and stop the base. */
static void estop_trip(void)
{
    core.estop = 1;
    core.rest_pending = 0;
    if (core.gate != SEAGR_GATE_STATE_STOPPED) {
        abort_to(SEAGR_GATE_STATE_STOPPED);
    }
    seagr_motion_hold(&core.motion, &core.cfg);
    event(SEAGR_EVENT_KIND_ESTOP_OPEN, 0u);
    event(SEAGR_EVENT_KIND_STOPPED, SEAGR_STOP_REASON_ESTOP);
}

/* The loop stayed closed for estop_release_ms: release to idle (unless the host's latch holds it).
 * Nothing moves until a gesture starts, a visitor too close gets the step-back only after fresh readings,
 * and a visitor inside, or one whose visit has not ended (out for less than leave_ms), must leave and come back first. */
static void estop_release(void)
{
    core.estop = 0;
    core.close_count = 0;  /* too close needs fresh readings: nothing moves at the instant of release */
    core.must_leave = (uint8_t)(core.must_leave | !core.out | core.visit);
    seagr_motion_rebase(&core.motion, &core.cfg);  /* the next motion starts from the held pose */
    if (core.gate == SEAGR_GATE_STATE_STOPPED && !core.latched) {
        go(SEAGR_GATE_STATE_IDLE);
    }
    event(SEAGR_EVENT_KIND_ESTOP_RELEASED, 0u);
}

/* Debounce the e-stop loop (estop_enabled 0 reads it as closed): open time is integrated over the
 * ticks (closed time pays it back at a quarter of the rate) and trips at estop_debounce_ms, so a loop
 * that chatters open and shut trips too; closed for estop_release_ms without a break releases.
 * Returns true when the latch changed. */
static bool estop_step(uint32_t delta_us)
{
    bool open = core.cfg.estop_enabled && !hal_estop_closed();
    if (open != (bool)core.estop_open) {
        core.estop_open = open;
        core.estop_since_us = core.now_us;
    }
    if (open) {
        uint32_t sum = core.estop_open_us + delta_us;
        core.estop_open_us = sum < SEAGR_ESTOP_DEBOUNCE_MS * 1000ul ? sum : SEAGR_ESTOP_DEBOUNCE_MS * 1000ul;
    } else {
        uint32_t back = delta_us >> 2;
        core.estop_open_us = core.estop_open_us > back ? core.estop_open_us - back : 0u;
    }
    uint32_t held_us = seagr_elapsed(core.now_us, core.estop_since_us);
    if (!core.estop && open && core.estop_open_us >= SEAGR_ESTOP_DEBOUNCE_MS * 1000ul) {
        core.estop_open_us = 0;
        estop_trip();
        return true;
    }
    if (core.estop && !open && held_us >= SEAGR_ESTOP_RELEASE_MS * 1000ul) {
        estop_release();
        return true;
    }
    return false;
}

/* CONFIG_SET: one value, all or nothing; calibration changes move the servos to their changed rest pose. */
static void on_config_set(const seagr_frame_t *f)
{
    seagr_config_set_msg_t msg;
    if (!seagr_config_set_unpack(f->payload, f->len, &msg)) {
        return;
    }
    const seagr_config_set_msg_t *c = &msg;
    bool moves = seagr_config_is_servo_key(c->key) || c->key == SEAGR_CONFIG_KEY_BASE_FITTED;
    seagr_config_t next = core.cfg;
    uint8_t reason = seagr_config_set(&next, c->key, c->index, c->value);
    if (reason == 0u && (moves || c->key == SEAGR_CONFIG_KEY_SLEW_US_PER_PERIOD)) {
        reason = motion_config_refusal();  /* the slew limit never loosens under a running motion, STOP or the e-stop */
    }
    if (reason == 0u && c->key == SEAGR_CONFIG_KEY_ESTOP_ENABLED && c->value == 0 && core.cfg.estop_enabled) {
        reason = estop_config_refusal();
    }
    if (reason == 0u) {
        core.cfg = next;
    }
    seagr_link_answer(&core.link, reason);
    if (reason) {
        return;
    }
    send_config(c->key, c->index);
    if (moves) {
        core.rest_pending = 1;
    }
}

/* CONFIG_SAVE: start writing the image; the answer comes when it is written and verified. */
static void on_config_save(const seagr_frame_t *f)
{
    (void)f;
    if (core.saving || (core.gate != SEAGR_GATE_STATE_IDLE && core.gate != SEAGR_GATE_STATE_FAULT)) {
        seagr_link_answer(&core.link, SEAGR_NACK_REASON_WRONG_STATE);
        return;
    }
    seagr_config_to_image(&core.cfg, (uint8_t)(core.seq + 1u), core.image);  /* into the other slot */
    core.saving = 1;
    core.save_at = 0;
    seagr_link_answer(&core.link, SEAGR_ANSWER_PENDING);
}

/* HELLO_REQ: a host (re)connects: forget the last sequence numbers and say who we are. */
static void on_hello_req(const seagr_frame_t *f)
{
    (void)f;
    seagr_link_answer(&core.link, 0u);
    seagr_link_forget(&core.link);
    send_hello();
}

/* HEARTBEAT: the host is alive (any frame from it counts: seagr_core_tick). */
static void on_heartbeat(const seagr_frame_t *f)
{
    (void)f;
    seagr_link_answer(&core.link, 0u);
}

/* STATUS_REQ: answer, then the status. */
static void on_status_req(const seagr_frame_t *f)
{
    (void)f;
    seagr_link_answer(&core.link, 0u);
    send_status();
}

/* CONFIG_GET: one value, or NACK for an unknown key or index. */
static void on_config_get(const seagr_frame_t *f)
{
    seagr_config_get_msg_t g;
    int16_t value = 0;
    if (seagr_config_get_unpack(f->payload, f->len, &g)) {
        uint8_t reason = seagr_config_get(&core.cfg, g.key, g.index, &value);
        seagr_link_answer(&core.link, reason);
        if (reason == 0u) {
            send_config(g.key, g.index);
        }
    }
}

/* CONFIG_DEFAULTS: while CONFIG_SAVE writes, defaults would leave RAM and EEPROM disagreeing about config_default. */
static void on_config_defaults(const seagr_frame_t *f)
{
    (void)f;
    uint8_t reason = core.saving ? (uint8_t)SEAGR_NACK_REASON_WRONG_STATE : motion_config_refusal();
    seagr_link_answer(&core.link, reason);
    if (reason == 0u) {
        seagr_config_defaults(&core.cfg);
        core.config_default = 1;
        core.rest_pending = 1;
    }
}

/* What the host may send and who runs it (in flash); each handler answers and checks the state it needs. */
typedef struct {
    uint8_t msg_id;
    void (*run)(const seagr_frame_t *f);
} handler_t;

static const handler_t HANDLERS[] SEAGR_ROM = {
    {SEAGR_MSG_HELLO_REQ, on_hello_req},
    {SEAGR_MSG_HEARTBEAT, on_heartbeat},
    {SEAGR_MSG_GREET, on_greet},
    {SEAGR_MSG_STATUS_REQ, on_status_req},
    {SEAGR_MSG_CONFIG_GET, on_config_get},
    {SEAGR_MSG_CONFIG_SET, on_config_set},
    {SEAGR_MSG_CONFIG_SAVE, on_config_save},
    {SEAGR_MSG_CONFIG_DEFAULTS, on_config_defaults},
    {SEAGR_MSG_STOP, on_stop},
    {SEAGR_MSG_RESUME, on_resume},
};

/* Validate the frame in core.link.frame (duplicate, known, from the host, its length), then run its handler. */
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
        handler_t h;
        seagr_rom_copy(&h, &HANDLERS[i], sizeof h);
        if (h.msg_id == f->msg_id) {
            h.run(f);
            return;
        }
    }
    seagr_link_answer(l, SEAGR_NACK_REASON_UNKNOWN_MSG);
}

/* Write the pending image into the slot not in force, one byte per tick, only the bytes that differ,
 * in address order (the CRC last); then verify, make it the slot in force and answer. A reset before
 * the last byte leaves this slot invalid and the other one in force. */
static void save_step(void)
{
    if (!core.saving || !hal_eeprom_ready()) {
        return;
    }
    uint16_t base = SEAGR_CONFIG_SLOT_ADDR(core.slot ^ 1u);
    while (core.save_at < SEAGR_CONFIG_IMAGE_BYTES &&
           hal_eeprom_read((uint16_t)(base + core.save_at)) == core.image[core.save_at]) {
        core.save_at++;
    }
    if (core.save_at < SEAGR_CONFIG_IMAGE_BYTES) {
        hal_eeprom_write((uint16_t)(base + core.save_at), core.image[core.save_at]);
        core.save_at++;
        return;
    }
    uint8_t reason = 0;
    for (uint8_t i = 0; i < SEAGR_CONFIG_IMAGE_BYTES; i++) {
        if (hal_eeprom_read((uint16_t)(base + i)) != core.image[i]) {
            reason = SEAGR_NACK_REASON_EEPROM;
        }
    }
    core.saving = 0;
    if (reason == 0u) {
        core.config_default = 0;
        core.slot ^= 1u;
        core.seq = seagr_config_image_seq(core.image);
    }
    seagr_link_answer_late(&core.link, reason);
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

/* Status LED: e-stop 10 Hz, fault 5 Hz, stopped 2 Hz, host offline 1 Hz, someone engaged steady, idle a blip every 2 s.
 * Evaluated every 10 ms only (its divisions are slow on the AVR). */
static void led_step(void)
{
    uint32_t t = core.uptime_ms;
    if ((uint32_t)(t - core.led_ms) < 10u) {
        return;
    }
    core.led_ms = t;
    uint8_t g = core.gate;
    bool on;
    if (core.estop) {
        on = (t / 50u) & 1u;  /* e-stop: 10 Hz */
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

/* Read n EEPROM bytes from addr into core.image. */
static void read_image(uint16_t addr, uint8_t n)
{
    for (uint8_t i = 0; i < n; i++) {
        core.image[i] = hal_eeprom_read((uint16_t)(addr + i));
    }
}

/* The configuration in force at boot: the valid slot with the newer sequence number, else a firmware 1.0
 * image, else the defaults. */
static void load_config(void)
{
    bool found = false;
    for (uint8_t slot = 0; slot < SEAGR_CONFIG_SLOTS; slot++) {
        read_image(SEAGR_CONFIG_SLOT_ADDR(slot), SEAGR_CONFIG_IMAGE_BYTES);
        uint8_t seq = seagr_config_image_seq(core.image);
        if ((!found || (int8_t)(uint8_t)(seq - core.seq) > 0) && seagr_config_from_image(core.image, &core.cfg)) {
            found = true;
            core.slot = slot;
            core.seq = seq;
        }
    }
    if (found) {
        return;
    }
    read_image(SEAGR_CONFIG_LEGACY_ADDR, SEAGR_CONFIG_LEGACY_IMAGE_BYTES);
    if (!seagr_config_from_legacy(core.image, &core.cfg)) {
        seagr_config_defaults(&core.cfg);
        core.config_default = 1;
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
    load_config();
    core.must_leave = 1;     /* until the first ping shows nobody inside, or whoever is there leaves */
    core.first_reading = 1;
    core.estop_since_us = now_us;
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
        /* The tick after a calibration change: its divisions get a tick of their own, before any command.
         * The glide to rest starts only where nothing else moves the robot (never over a step-back). */
        core.rest_pending = 0;
        busy = true;
        seagr_motion_rebase(&core.motion, &core.cfg);
        uint8_t g = core.gate;
        if (g == SEAGR_GATE_STATE_IDLE || g == SEAGR_GATE_STATE_ENTERING || g == SEAGR_GATE_STATE_FAULT ||
            g == SEAGR_GATE_STATE_DONE) {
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
    busy = estop_step(tick_us) || busy;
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
        event(SEAGR_EVENT_KIND_GESTURE_DONE, finished);
    }
    save_step();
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
