/* seagr_gesture.c: the one table of gesture keyframes and the engine that plays them through the calibration. */
#include "seagr_gesture.h"
#include "seagr_hal.h"       /* hal_servo_write_us */
#include "seagr_protocol.h"  /* enum seagr_gesture, enum seagr_servo */
#include "seagr_util.h"      /* SEAGR_ROM, seagr_rom_copy, seagr_mul_q15, seagr_reached */

#define EASE_SMOOTH 0u  /* minimum-jerk: zero velocity and acceleration at both ends */
#define EASE_FAST 1u    /* ease-out: full speed at once, soft arrival (step-back) */
#define MAX_KEYS 4u

/* One keyframe: its share of T_base (1/256), the easing into it, and each joint's angle at the
 * gesture's reference amplitude (degrees from neutral; + = head down, torso forward, arm forward, elbow open). */
typedef struct keyframe {
    uint8_t span_q8;
    uint8_t ease;
    int8_t deg[SEAGR_JOINTS];
} keyframe_t;

/* A gesture: reference amplitude of its primary joint, default duration, keyframes, hold at the end. */
typedef struct gesture_def {
    uint8_t ref_deg;
    uint8_t keys;
    uint8_t hold;
    uint16_t default_ms;
    keyframe_t key[MAX_KEYS];
} gesture_def_t;

/* The gesture table (DESIGN section 3; tune on hardware here and only here). Index = enum seagr_gesture:
 * one row per gesture of protocol/seagr.toml, checked by the build (SEAGR_GESTURE_TABLE_CHECK below). */
static const gesture_def_t GESTURES[] SEAGR_ROM = {
    /* default: never played (resolved to the culture's gesture) */
    {1u, 1u, 0u, 600u, {{255u, EASE_SMOOTH, {0, 0, 0, 0, 0}}}},
    /* nod: head down 15 degrees, a short hold, back; 0.5 s */
    {15u, 3u, 0u, 500u, {{102u, EASE_SMOOTH, {15, 0, 0, 0, 0}}, {26u, EASE_SMOOTH, {15, 0, 0, 0, 0}},
                         {128u, EASE_SMOOTH, {0, 0, 0, 0, 0}}}},
    /* bow: torso forward 15 degrees with the head following, hold, back; 1.8 s */
    {15u, 3u, 0u, 1800u, {{90u, EASE_SMOOTH, {4, 15, 0, 0, 0}}, {64u, EASE_SMOOTH, {4, 15, 0, 0, 0}},
                          {102u, EASE_SMOOTH, {0, 0, 0, 0, 0}}}},
    /* namaste: hands together in front, slight head bow, hold, back; 2 s */
    {12u, 4u, 0u, 2000u, {{77u, EASE_SMOOTH, {0, 0, 40, 40, 0}}, {51u, EASE_SMOOTH, {12, 0, 40, 40, 0}},
                          {51u, EASE_SMOOTH, {12, 0, 40, 40, 0}}, {77u, EASE_SMOOTH, {0, 0, 0, 0, 0}}}},
    /* wai: as namaste with the hands higher and a deeper head bow; 2 s */
    {14u, 4u, 0u, 2000u, {{77u, EASE_SMOOTH, {0, 0, 60, 60, 0}}, {51u, EASE_SMOOTH, {14, 6, 60, 60, 0}},
                          {51u, EASE_SMOOTH, {14, 6, 60, 60, 0}}, {77u, EASE_SMOOTH, {0, 0, 0, 0, 0}}}},
    /* handshake invitation: right shoulder forward, elbow open, held, back; 2 s */
    {40u, 3u, 0u, 2000u, {{64u, EASE_SMOOTH, {0, 0, 0, 40, 30}}, {128u, EASE_SMOOTH, {0, 0, 0, 40, 30}},
                          {64u, EASE_SMOOTH, {0, 0, 0, 0, 0}}}},
    /* verbal greeting: neutral posture, slight head tilt while speaking; 1.5 s */
    {6u, 3u, 0u, 1500u, {{64u, EASE_SMOOTH, {6, 0, 0, 0, 0}}, {128u, EASE_SMOOTH, {6, 0, 0, 0, 0}},
                         {64u, EASE_SMOOTH, {0, 0, 0, 0, 0}}}},
    /* still: no motion for the length of the speech */
    {1u, 1u, 0u, 1500u, {{255u, EASE_SMOOTH, {0, 0, 0, 0, 0}}}},
    /* rest: back to the neutral pose from wherever the robot is */
    {1u, 1u, 0u, 600u, {{255u, EASE_SMOOTH, {0, 0, 0, 0, 0}}}},
    /* step back: torso leans back 15 degrees at once, arms and head to neutral; held until clear */
    {15u, 1u, 1u, 250u, {{255u, EASE_FAST, {0, -15, 0, 0, 0}}}},
};
SEAGR_GESTURE_TABLE_CHECK(GESTURES);

/* The table entry of a gesture (copied out of flash). */
static void load(uint8_t gesture, gesture_def_t *def)
{
    seagr_rom_copy(def, &GESTURES[gesture < SEAGR_GESTURE_COUNT ? gesture : SEAGR_GESTURE_REST], sizeof *def);
}

/* The gesture's own G_base (degrees) and T_base (ms), used when GREET overrides the culture's gesture. */
void seagr_gesture_defaults(uint8_t gesture, uint8_t *amplitude_deg, uint16_t *duration_ms)
{
    gesture_def_t def;
    load(gesture, &def);
    *amplitude_deg = def.ref_deg;
    *duration_ms = def.default_ms;
}

/* Pulse for an excursion of pose_dd (0.1 degree), clamped to the calibration and 500..2500 us. */
uint16_t seagr_motion_pulse_us(const seagr_servo_cal_t *cal, int32_t pose_dd)
{
    if (pose_dd > 1800) {
        pose_dd = 1800;
    } else if (pose_dd < -1800) {
        pose_dd = -1800;
    }
    /* pose_dd * us_per_10deg / 100, rounded, as a multiply and shift (2621 / 2^18 = 1 / 100.015): no division */
    int32_t offset = (pose_dd * (int32_t)cal->us_per_10deg * 2621 + 131072) >> 18;
    int32_t pulse = (int32_t)cal->neutral_us + (int32_t)cal->direction * offset;
    int32_t lo = cal->min_us > SEAGR_PULSE_MIN_US ? cal->min_us : (int32_t)SEAGR_PULSE_MIN_US;
    int32_t hi = cal->max_us < SEAGR_PULSE_MAX_US ? cal->max_us : (int32_t)SEAGR_PULSE_MAX_US;
    if (pulse < lo) {
        pulse = lo;
    }
    if (pulse > hi) {
        pulse = hi;
    }
    return (uint16_t)pulse;
}

/* Write a servo when its pulse changed. */
static void write(seagr_motion_t *m, uint8_t channel, uint16_t pulse_us)
{
    if (m->pulse_us[channel] != pulse_us) {
        m->pulse_us[channel] = pulse_us;
        hal_servo_write_us(channel, pulse_us);
    }
}

/* The base pulse now: off when not fitted, its neutral (stopped) or driving back. */
static void write_base(seagr_motion_t *m, const seagr_config_t *cfg)
{
    const seagr_servo_cal_t *cal = &cfg->servo[SEAGR_SERVO_BASE];
    if (!cfg->base_fitted) {
        write(m, SEAGR_SERVO_BASE, 0u);
        return;
    }
    int32_t offset_dd = m->base_driving ? -(int32_t)SEAGR_BASE_BACK_US * 100 / cal->us_per_10deg : 0;
    write(m, SEAGR_SERVO_BASE, seagr_motion_pulse_us(cal, offset_dd));
}

/* Write every joint's pulse for the commanded pose, each moved at most slew_us_per_period from the
 * pulse it has (a channel that was off gets its pulse at once); held joints keep theirs. Each call is
 * one pose write: it counts as writing every joint, changed or not. */
static void write_pose(seagr_motion_t *m, const seagr_config_t *cfg, uint32_t now_us)
{
    uint16_t slew = cfg->slew_us_per_period;
    /* A pose written sooner than a servo period after the last one (a motion started between two) may fall
     * into the same HAL servo period as the last one, which then never reaches the servo: it stays within
     * slew of both the last two pulses (a joint where they are more than the slew apart, as after the slew
     * was lowered, keeps its pulse). A third pose within a period writes nothing. */
    bool early = seagr_elapsed(now_us, m->last_pose_us) < SEAGR_SERVO_PERIOD_US;
    bool crowded = early && seagr_elapsed(now_us, m->prev_pose_us) < SEAGR_SERVO_PERIOD_US;
    m->prev_pose_us = m->last_pose_us;
    m->last_pose_us = now_us;
    for (uint8_t j = 0; j < SEAGR_JOINTS; j++) {
        uint16_t have = m->pulse_us[j];
        uint16_t prev = m->prev_us[j];
        m->prev_us[j] = have;
        if (m->held || crowded) {
            continue;
        }
        uint16_t want = seagr_motion_pulse_us(&cfg->servo[j], m->pose_dd[j]);
        uint16_t lo = have;
        uint16_t hi = have;
        if (early && prev != 0u) {
            lo = prev < have ? prev : have;
            hi = prev > have ? prev : have;
        }
        if (have != 0u && hi - lo > slew) {
            want = have;
        } else if (have != 0u && want > lo + slew) {
            want = (uint16_t)(lo + slew);
        } else if (have != 0u && want + slew < hi) {
            want = (uint16_t)(hi - slew);
        }
        write(m, j, want);
    }
    write_base(m, cfg);
}

/* Reset at the neutral pose and write the rest pulses. */
void seagr_motion_init(seagr_motion_t *m, const seagr_config_t *cfg, uint32_t now_us)
{
    *m = (seagr_motion_t){0};
    m->gesture = SEAGR_GESTURE_NONE;
    m->next_pose_us = now_us;
    m->last_pose_us = now_us - SEAGR_SERVO_PERIOD_US;
    m->prev_pose_us = now_us - 2u * SEAGR_SERVO_PERIOD_US;
    write_pose(m, cfg, now_us);
}

/* Duration of keyframe k's segment in us: span/256 of T_base, times beta. */
static uint32_t segment_us(const seagr_motion_t *m, const gesture_def_t *def, uint8_t k)
{
    uint32_t nominal_us = ((uint32_t)def->key[k].span_q8 * m->duration_ms * 125u) >> 5;
    return seagr_mul_q15(nominal_us, m->beta_q15);
}

/* Target of keyframe k in 0.1 degree: the table angle times the gesture's gain (G_base / reference, alpha). */
static void target(const seagr_motion_t *m, const gesture_def_t *def, uint8_t k, int16_t out_dd[SEAGR_JOINTS])
{
    for (uint8_t j = 0; j < SEAGR_JOINTS; j++) {
        int32_t deg = def->key[k].deg[j];
        uint32_t mag_dd = ((uint32_t)(deg < 0 ? -deg : deg) * m->gain_q12) >> 12;
        if (mag_dd > 1800u) {
            mag_dd = 1800u; /* never more than 180 degrees from neutral (the calibration clamps further) */
        }
        out_dd[j] = (int16_t)(deg < 0 ? -(int32_t)mag_dd : (int32_t)mag_dd);
    }
}

/* Enter segment k, starting from the commanded pose. */
static void enter(seagr_motion_t *m, const gesture_def_t *def, uint8_t k, uint32_t start_us)
{
    m->segment = k;
    m->segment_start_us = start_us;
    m->segment_us = segment_us(m, def, k);
    for (uint8_t j = 0; j < SEAGR_JOINTS; j++) {
        m->from_dd[j] = m->pose_dd[j];
    }
    target(m, def, k, m->to_dd);
}

/* Start a gesture from the pose it is in now (0 amplitude/duration = its own defaults). */
void seagr_motion_start(seagr_motion_t *m, uint8_t gesture, uint8_t amplitude_deg,
                        uint16_t duration_ms, uint16_t alpha_q15, uint16_t beta_q15, uint32_t now_us)
{
    gesture_def_t def;
    load(gesture, &def);
    m->gesture = gesture;
    m->amplitude_deg = amplitude_deg ? amplitude_deg : def.ref_deg;
    m->duration_ms = duration_ms ? duration_ms : def.default_ms;
    m->alpha_q15 = alpha_q15;
    m->beta_q15 = beta_q15;
    m->held = 0;
    /* 0.1 degree per table degree, Q12: 10 x G_base / reference x alpha; the one division per gesture */
    m->gain_q12 = seagr_mul_q15((uint32_t)m->amplitude_deg * 40960u / def.ref_deg, alpha_q15);
    enter(m, &def, 0, now_us);
    /* the next seagr_motion_tick writes the first pose (and reports a 0 ms gesture done), unless the last
     * pose already followed another within a servo period: then the first one waits for the next period */
    if (seagr_elapsed(now_us, m->prev_pose_us) >= SEAGR_SERVO_PERIOD_US) {
        m->next_pose_us = now_us;
    }
}

/* Stop where it is (the caller starts what comes next); returns the gesture that was running or NONE. */
uint8_t seagr_motion_abort(seagr_motion_t *m)
{
    uint8_t was = m->gesture;
    m->gesture = SEAGR_GESTURE_NONE;
    return was;
}

/* After a calibration change: re-express the pose from the pulses now held. */
void seagr_motion_rebase(seagr_motion_t *m, const seagr_config_t *cfg)
{
    for (uint8_t j = 0; j < SEAGR_JOINTS; j++) {
        const seagr_servo_cal_t *cal = &cfg->servo[j];
        int32_t pose_dd = ((int32_t)m->pulse_us[j] - cal->neutral_us) * cal->direction * 100 / cal->us_per_10deg;
        m->pose_dd[j] = (int16_t)(pose_dd > 1800 ? 1800 : pose_dd < -1800 ? -1800 : pose_dd);
    }
}

/* E-stop: stop the motion and the base; every joint keeps its pulse until the next start. */
void seagr_motion_hold(seagr_motion_t *m, const seagr_config_t *cfg)
{
    m->gesture = SEAGR_GESTURE_NONE;
    m->held = 1;
    seagr_motion_base_stop(m, cfg);
}

/* Drive the base back now (when fitted) for SEAGR_BASE_BACK_MS. */
void seagr_motion_base_back(seagr_motion_t *m, const seagr_config_t *cfg, uint32_t now_us)
{
    m->base_driving = cfg->base_fitted;
    m->base_until_us = now_us + SEAGR_BASE_BACK_MS * 1000ul;
    write_base(m, cfg);
}

/* Stop the base drive now. */
void seagr_motion_base_stop(seagr_motion_t *m, const seagr_config_t *cfg)
{
    m->base_driving = 0;
    write_base(m, cfg);
}

/* Easing of a Q1.15 progress t into a Q1.15 position. */
static uint32_t ease(uint8_t kind, uint32_t t)
{
    if (kind == EASE_FAST) {
        uint32_t u = 32768u - t;
        return 32768u - ((u * u) >> 15);
    }
    uint32_t t2 = (t * t) >> 15;
    uint32_t t3 = (t2 * t) >> 15;
    uint32_t poly = (uint32_t)10u * 32768u - 15u * t + 6u * t2;  /* 10 - 15t + 6t^2, never negative; 32-bit on the AVR too */
    return (t3 * (poly >> 3)) >> 12;
}

/* elapsed_us / span_us in Q1.15 (elapsed_us < span_us), in 32-bit arithmetic. */
static uint32_t progress_q15(uint32_t elapsed_us, uint32_t span_us)
{
    while (span_us > 0xFFFFu) {
        span_us >>= 1;
        elapsed_us >>= 1;
    }
    return (elapsed_us << 15) / span_us;
}

/* Write the next servo period's pose when due; returns the gesture that finished this tick, or SEAGR_GESTURE_NONE. */
uint8_t seagr_motion_tick(seagr_motion_t *m, const seagr_config_t *cfg, uint32_t now_us)
{
    if (m->base_driving && seagr_reached(now_us, m->base_until_us)) {
        seagr_motion_base_stop(m, cfg);
    }
    if (!seagr_reached(now_us, m->next_pose_us)) {
        return SEAGR_GESTURE_NONE;
    }
    /* the next pose a whole servo period after this one (only a start comes sooner, see write_pose), so the
     * slew limit holds from one servo period of the HAL to the next */
    m->next_pose_us = now_us + SEAGR_SERVO_PERIOD_US;
    if (m->gesture == SEAGR_GESTURE_NONE) {
        write_pose(m, cfg, now_us);
        return SEAGR_GESTURE_NONE;
    }
    gesture_def_t def;
    load(m->gesture, &def);
    uint32_t at_us = now_us + SEAGR_SERVO_PERIOD_US; /* a write takes effect by the next servo period: aim at that instant */
    uint8_t finished = SEAGR_GESTURE_NONE;
    while (seagr_elapsed(at_us, m->segment_start_us) >= m->segment_us) {
        for (uint8_t j = 0; j < SEAGR_JOINTS; j++) {
            m->pose_dd[j] = m->to_dd[j];
        }
        if (m->segment + 1u >= def.keys) {
            if (!def.hold) {
                finished = m->gesture;
                m->gesture = SEAGR_GESTURE_NONE;
            }
            break;
        }
        enter(m, &def, (uint8_t)(m->segment + 1u), m->segment_start_us + m->segment_us);
    }
    if (m->gesture != SEAGR_GESTURE_NONE && seagr_elapsed(at_us, m->segment_start_us) < m->segment_us) {
        uint32_t s_q15 = ease(def.key[m->segment].ease, progress_q15(seagr_elapsed(at_us, m->segment_start_us), m->segment_us));
        for (uint8_t j = 0; j < SEAGR_JOINTS; j++) {
            int32_t span = (int32_t)m->to_dd[j] - m->from_dd[j];
            m->pose_dd[j] = (int16_t)(m->from_dd[j] + span * (int32_t)s_q15 / 32768);
        }
    }
    write_pose(m, cfg, now_us);
    return finished;
}
