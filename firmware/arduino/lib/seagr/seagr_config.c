/* seagr_config.c: configuration defaults, range and consistency checks, and the CRC-protected EEPROM image. */
#include "seagr_config.h"
#include "seagr_frame.h"  /* seagr_crc16 */

/* Default calibration: a standard hobby servo, 1500 us neutral, about 1000 us per 90 degrees. */
static void servo_defaults(seagr_servo_cal_t *s)
{
    s->min_us = 800u;
    s->max_us = 2200u;
    s->neutral_us = 1500u;
    s->direction = 1;
    s->us_per_10deg = 111u;
}

/* Fill cfg with the defaults. */
void seagr_config_defaults(seagr_config_t *cfg)
{
    cfg->d_min_mm = 500u;
    cfg->d_max_mm = 2500u;
    cfg->dwell_ms = 300u;
    cfg->hysteresis_mm = 150u;
    cfg->leave_ms = 1000u;
    cfg->host_timeout_ms = 1500u;
    cfg->base_fitted = 0u;
    for (uint8_t i = 0; i < SEAGR_SERVO_COUNT; i++) {
        servo_defaults(&cfg->servo[i]);
    }
}

/* True when lo <= v <= hi. */
static bool in_range(uint16_t v, uint16_t lo, uint16_t hi)
{
    return v >= lo && v <= hi;
}

/* True when every value is inside its range and the values agree with each other. */
bool seagr_config_valid(const seagr_config_t *cfg)
{
    if (!in_range(cfg->d_min_mm, 100u, 3000u) || !in_range(cfg->d_max_mm, 300u, 4000u) ||
        !in_range(cfg->dwell_ms, 0u, 10000u) || !in_range(cfg->hysteresis_mm, 0u, 1000u) ||
        !in_range(cfg->leave_ms, 100u, 30000u) || !in_range(cfg->host_timeout_ms, 100u, 30000u) ||
        cfg->base_fitted > 1u) {
        return false;
    }
    /* clearing too-close must land inside the zone; leaving must stay within sonar range */
    if ((uint32_t)cfg->d_min_mm + cfg->hysteresis_mm >= cfg->d_max_mm ||
        (uint32_t)cfg->d_max_mm + cfg->hysteresis_mm > 4300u) {
        return false;
    }
    for (uint8_t i = 0; i < SEAGR_SERVO_COUNT; i++) {
        const seagr_servo_cal_t *s = &cfg->servo[i];
        if (!in_range(s->min_us, SEAGR_PULSE_MIN_US, SEAGR_PULSE_MAX_US) ||
            !in_range(s->max_us, SEAGR_PULSE_MIN_US, SEAGR_PULSE_MAX_US) || s->min_us >= s->max_us ||
            !in_range(s->neutral_us, s->min_us, s->max_us) || (s->direction != 1 && s->direction != -1) ||
            !in_range(s->us_per_10deg, 10u, 250u)) {
            return false;
        }
    }
    return true;
}

/* True for the keys that take a servo index (servo_min_us ... servo_us_per_10deg). */
bool seagr_config_is_servo_key(uint8_t key)
{
    return key >= SEAGR_CONFIG_KEY_SERVO_MIN_US && key <= SEAGR_CONFIG_KEY_SERVO_US_PER_10DEG;
}

/* Address of the field a key names, with its width; NULL for an unknown key or index. */
static void *field(seagr_config_t *cfg, uint8_t key, uint8_t index, uint8_t *width)
{
    bool servo = seagr_config_is_servo_key(key);
    if (servo ? index >= SEAGR_SERVO_COUNT : index != 0u) {
        return 0;
    }
    seagr_servo_cal_t *s = servo ? &cfg->servo[index] : 0;
    *width = 2u;
    switch (key) {
    case SEAGR_CONFIG_KEY_D_MIN_MM: return &cfg->d_min_mm;
    case SEAGR_CONFIG_KEY_D_MAX_MM: return &cfg->d_max_mm;
    case SEAGR_CONFIG_KEY_DWELL_MS: return &cfg->dwell_ms;
    case SEAGR_CONFIG_KEY_HYSTERESIS_MM: return &cfg->hysteresis_mm;
    case SEAGR_CONFIG_KEY_LEAVE_MS: return &cfg->leave_ms;
    case SEAGR_CONFIG_KEY_HOST_TIMEOUT_MS: return &cfg->host_timeout_ms;
    case SEAGR_CONFIG_KEY_BASE_FITTED: *width = 1u; return &cfg->base_fitted;
    case SEAGR_CONFIG_KEY_SERVO_MIN_US: return &s->min_us;
    case SEAGR_CONFIG_KEY_SERVO_MAX_US: return &s->max_us;
    case SEAGR_CONFIG_KEY_SERVO_NEUTRAL_US: return &s->neutral_us;
    case SEAGR_CONFIG_KEY_SERVO_DIRECTION: *width = 0u; return &s->direction;
    case SEAGR_CONFIG_KEY_SERVO_US_PER_10DEG: *width = 1u; return &s->us_per_10deg;
    default: return 0;
    }
}

/* Read one value; 0 or a seagr_nack_reason (bad_key). */
uint8_t seagr_config_get(const seagr_config_t *cfg, uint8_t key, uint8_t index, int16_t *value)
{
    uint8_t width = 0;
    const void *p = field((seagr_config_t *)cfg, key, index, &width);
    if (p == 0) {
        return SEAGR_NACK_REASON_BAD_KEY;
    }
    if (width == 2u) {
        *value = (int16_t)*(const uint16_t *)p;
    } else if (width == 1u) {
        *value = (int16_t)*(const uint8_t *)p;
    } else {
        *value = (int16_t)*(const int8_t *)p;
    }
    return 0;
}

/* Change one value, all or nothing; 0 or a seagr_nack_reason (bad_key, bad_value). */
uint8_t seagr_config_set(seagr_config_t *cfg, uint8_t key, uint8_t index, int16_t value)
{
    seagr_config_t next = *cfg;
    uint8_t width = 0;
    void *p = field(&next, key, index, &width);
    if (p == 0) {
        return SEAGR_NACK_REASON_BAD_KEY;
    }
    if (value < (width == 0u ? -128 : 0) || value > (width == 2u ? 32767 : width == 1u ? 255 : 127)) {
        return SEAGR_NACK_REASON_BAD_VALUE;
    }
    if (width == 2u) {
        *(uint16_t *)p = (uint16_t)value;
    } else if (width == 1u) {
        *(uint8_t *)p = (uint8_t)value;
    } else {
        *(int8_t *)p = (int8_t)value;
    }
    if (!seagr_config_valid(&next)) {
        return SEAGR_NACK_REASON_BAD_VALUE;
    }
    *cfg = next;
    return 0;
}

/* Append a 16-bit value little-endian at image[*at]. */
static void put16(uint8_t *image, uint8_t *at, uint16_t v)
{
    image[(*at)++] = (uint8_t)v;
    image[(*at)++] = (uint8_t)(v >> 8);
}

/* Read a 16-bit little-endian value at image[*at]. */
static uint16_t get16(const uint8_t *image, uint8_t *at)
{
    uint16_t v = (uint16_t)(image[*at] | (uint16_t)image[*at + 1u] << 8);
    *at = (uint8_t)(*at + 2u);
    return v;
}

/* The EEPROM image of cfg. */
void seagr_config_to_image(const seagr_config_t *cfg, uint8_t image[SEAGR_CONFIG_IMAGE_BYTES])
{
    uint8_t at = 0;
    image[at++] = SEAGR_CONFIG_MAGIC;
    image[at++] = SEAGR_CONFIG_LAYOUT;
    image[at++] = SEAGR_CONFIG_DATA_BYTES;
    put16(image, &at, cfg->d_min_mm);
    put16(image, &at, cfg->d_max_mm);
    put16(image, &at, cfg->dwell_ms);
    put16(image, &at, cfg->hysteresis_mm);
    put16(image, &at, cfg->leave_ms);
    put16(image, &at, cfg->host_timeout_ms);
    image[at++] = cfg->base_fitted;
    for (uint8_t i = 0; i < SEAGR_SERVO_COUNT; i++) {
        const seagr_servo_cal_t *s = &cfg->servo[i];
        put16(image, &at, s->min_us);
        put16(image, &at, s->max_us);
        put16(image, &at, s->neutral_us);
        image[at++] = (uint8_t)s->direction;
        image[at++] = s->us_per_10deg;
    }
    uint16_t crc = seagr_crc16(SEAGR_CRC_INIT, image, at);
    image[at++] = (uint8_t)(crc >> 8);
    image[at] = (uint8_t)crc;
}

/* Decode an EEPROM image; false (cfg untouched) when anything in it is wrong. */
bool seagr_config_from_image(const uint8_t image[SEAGR_CONFIG_IMAGE_BYTES], seagr_config_t *cfg)
{
    const uint8_t body = (uint8_t)(SEAGR_CONFIG_IMAGE_BYTES - 2u);
    if (image[0] != SEAGR_CONFIG_MAGIC || image[1] != SEAGR_CONFIG_LAYOUT || image[2] != SEAGR_CONFIG_DATA_BYTES) {
        return false;
    }
    uint16_t crc = seagr_crc16(SEAGR_CRC_INIT, image, body);
    if (image[body] != (uint8_t)(crc >> 8) || image[body + 1u] != (uint8_t)crc) {
        return false;
    }
    seagr_config_t next;
    uint8_t at = 3u;
    next.d_min_mm = get16(image, &at);
    next.d_max_mm = get16(image, &at);
    next.dwell_ms = get16(image, &at);
    next.hysteresis_mm = get16(image, &at);
    next.leave_ms = get16(image, &at);
    next.host_timeout_ms = get16(image, &at);
    next.base_fitted = image[at++];
    for (uint8_t i = 0; i < SEAGR_SERVO_COUNT; i++) {
        seagr_servo_cal_t *s = &next.servo[i];
        s->min_us = get16(image, &at);
        s->max_us = get16(image, &at);
        s->neutral_us = get16(image, &at);
        s->direction = (int8_t)image[at++];
        s->us_per_10deg = image[at++];
    }
    if (!seagr_config_valid(&next)) {
        return false;
    }
    *cfg = next;
    return true;
}
