/* seagr_gesture.h: keyframe gesture engine: alpha-scaled excursions, beta-scaled durations, smooth motion at the 20 ms servo period, calibrated outputs. */
#ifndef SEAGR_GESTURE_H
#define SEAGR_GESTURE_H

#include <stdbool.h>        /* bool */
#include <stdint.h>         /* uint32_t ... */
#include "seagr_config.h"   /* seagr_config_t */

#ifdef __cplusplus
extern "C" {
#endif

#define SEAGR_JOINTS 5u              /* head, torso, left shoulder, right shoulder, right elbow */
#define SEAGR_BASE_BACK_US 200u      /* base drive speed while stepping back (offset from its neutral) */
#define SEAGR_BASE_BACK_MS 800u      /* how long the base drives back per step-back */
#define SEAGR_GESTURE_NONE 0xFFu     /* no gesture running */

/* The running motion and the pose last commanded. */
typedef struct seagr_motion {
    uint8_t gesture;            /* enum seagr_gesture, or SEAGR_GESTURE_NONE */
    uint8_t segment;            /* keyframe being approached */
    uint8_t amplitude_deg;      /* G_base of the primary joint */
    uint16_t alpha_q15;         /* excursion scale */
    uint16_t beta_q15;          /* duration scale */
    uint16_t duration_ms;       /* T_base */
    uint32_t gain_q12;          /* 0.1 degree per table degree (Q12): 10 x G_base / reference x alpha */
    uint32_t segment_start_us;
    uint32_t segment_us;
    uint32_t next_pose_us;      /* when the next servo period's pose is due */
    uint32_t last_pose_us;      /* when the last pose was written */
    uint32_t prev_pose_us;      /* when the pose before it was written */
    uint32_t base_until_us;     /* base drives back until then */
    uint8_t base_driving;
    uint8_t held;               /* e-stop: every joint keeps its pulse until the next start */
    int16_t from_dd[SEAGR_JOINTS];  /* pose at segment start, 0.1 degree from neutral */
    int16_t to_dd[SEAGR_JOINTS];    /* pose at segment end */
    int16_t pose_dd[SEAGR_JOINTS];  /* pose last commanded */
    uint16_t pulse_us[SEAGR_SERVO_COUNT];  /* pulses last written */
    uint16_t prev_us[SEAGR_JOINTS];        /* each joint's pulse before the last pose write (0: it was off) */
} seagr_motion_t;

/* Reset at the neutral pose and write the rest pulses. */
void seagr_motion_init(seagr_motion_t *m, const seagr_config_t *cfg, uint32_t now_us);

/* Start a gesture from the pose it is in now; amplitude_deg/duration_ms 0 = the gesture's own defaults.
 * Its first pose is written by the next seagr_motion_tick. */
void seagr_motion_start(seagr_motion_t *m, uint8_t gesture, uint8_t amplitude_deg,
                        uint16_t duration_ms, uint16_t alpha_q15, uint16_t beta_q15, uint32_t now_us);

/* Stop where it is (the caller starts what comes next); returns the gesture that was running or NONE. */
uint8_t seagr_motion_abort(seagr_motion_t *m);

/* Write the next servo period's pose when due; returns the gesture that finished this tick, or
 * SEAGR_GESTURE_NONE. A step-back never finishes: it holds the retreat pose until the next start. Poses
 * are SEAGR_SERVO_PERIOD_US apart (a start's first pose may come sooner, at most once a period), and no
 * joint's pulse moves more than cfg->slew_us_per_period from one HAL servo period to the next (the first
 * pulse of a channel that was off excepted), whatever the pose asks for and however the slew changes. */
uint8_t seagr_motion_tick(seagr_motion_t *m, const seagr_config_t *cfg, uint32_t now_us);

/* After a calibration change: re-express the pose from the pulses now held, so the next motion starts there. */
void seagr_motion_rebase(seagr_motion_t *m, const seagr_config_t *cfg);

/* E-stop: stop the motion and the base; every joint keeps the pulse it has until the next start. */
void seagr_motion_hold(seagr_motion_t *m, const seagr_config_t *cfg);

/* Drive the base back now (when fitted) for SEAGR_BASE_BACK_MS. */
void seagr_motion_base_back(seagr_motion_t *m, const seagr_config_t *cfg, uint32_t now_us);

/* Stop the base drive now. */
void seagr_motion_base_stop(seagr_motion_t *m, const seagr_config_t *cfg);

/* Pulse for an excursion of pose_dd (0.1 degree) on a servo, clamped to its calibration and 500..2500 us. */
uint16_t seagr_motion_pulse_us(const seagr_servo_cal_t *cal, int32_t pose_dd);

/* The gesture's own G_base (degrees) and T_base (ms), used when GREET overrides the culture's gesture. */
void seagr_gesture_defaults(uint8_t gesture, uint8_t *amplitude_deg, uint16_t *duration_ms);

#ifdef __cplusplus
}
#endif

#endif /* SEAGR_GESTURE_H */
