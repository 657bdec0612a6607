/* seagr_config.h: the robot's configuration (gate distances and times, servo calibration), its limits and its EEPROM image. */
#ifndef SEAGR_CONFIG_H
#define SEAGR_CONFIG_H

#include <stdbool.h>         /* bool */
#include <stdint.h>          /* uint16_t ... */
#include "seagr_hal.h"       /* SEAGR_SERVO_COUNT */
#include "seagr_protocol.h"  /* enum seagr_config_key, enum seagr_nack_reason, SEAGR_MUST_CHECK */

#ifdef __cplusplus
extern "C" {
#endif

/* Hard limits of every servo output, whatever the calibration says (DESIGN section 2). */
#define SEAGR_PULSE_MIN_US 500u
#define SEAGR_PULSE_MAX_US 2500u

/* One servo's calibration. */
typedef struct seagr_servo_cal {
    uint16_t min_us;        /* calibrated minimum pulse */
    uint16_t max_us;        /* calibrated maximum pulse */
    uint16_t neutral_us;    /* pulse at the neutral pose (stop, for the base drive) */
    int8_t direction;       /* +1 or -1: sign of a positive excursion */
    uint8_t us_per_10deg;   /* pulse change for 10 degrees */
} seagr_servo_cal_t;

/* Everything CONFIG_GET / CONFIG_SET can reach. */
typedef struct seagr_config {
    uint16_t d_min_mm;
    uint16_t d_max_mm;
    uint16_t dwell_ms;
    uint16_t hysteresis_mm;
    uint16_t leave_ms;
    uint16_t host_timeout_ms;
    uint8_t base_fitted;
    seagr_servo_cal_t servo[SEAGR_SERVO_COUNT];
} seagr_config_t;

/* EEPROM image: magic, layout version, data length, data, CRC-16/CCITT-FALSE (big-endian) over all before it. */
#define SEAGR_CONFIG_MAGIC 0x5Eu
#define SEAGR_CONFIG_LAYOUT 1u
#define SEAGR_CONFIG_DATA_BYTES (13u + 8u * SEAGR_SERVO_COUNT)
#define SEAGR_CONFIG_IMAGE_BYTES (3u + SEAGR_CONFIG_DATA_BYTES + 2u)
#define SEAGR_CONFIG_EEPROM_ADDR 0u

/* Fill cfg with the defaults (d_min 500 mm, d_max 2500 mm, dwell 300 ms, ...). */
void seagr_config_defaults(seagr_config_t *cfg);

/* True when every value is inside its range and the values agree with each other. */
bool seagr_config_valid(const seagr_config_t *cfg);

/* Read one value; 0 or a seagr_nack_reason (bad_key). */
SEAGR_MUST_CHECK uint8_t seagr_config_get(const seagr_config_t *cfg, uint8_t key, uint8_t index, int16_t *value);

/* Change one value, all or nothing; 0 or a seagr_nack_reason (bad_key, bad_value). */
SEAGR_MUST_CHECK uint8_t seagr_config_set(seagr_config_t *cfg, uint8_t key, uint8_t index, int16_t value);

/* True for the keys that take a servo index (servo_min_us ... servo_us_per_10deg). */
bool seagr_config_is_servo_key(uint8_t key);

/* The EEPROM image of cfg. */
void seagr_config_to_image(const seagr_config_t *cfg, uint8_t image[SEAGR_CONFIG_IMAGE_BYTES]);

/* Decode an EEPROM image; false (cfg untouched) for a wrong magic, layout, length, CRC or an invalid value. */
SEAGR_MUST_CHECK bool seagr_config_from_image(const uint8_t image[SEAGR_CONFIG_IMAGE_BYTES], seagr_config_t *cfg);

#ifdef __cplusplus
}
#endif

#endif /* SEAGR_CONFIG_H */
