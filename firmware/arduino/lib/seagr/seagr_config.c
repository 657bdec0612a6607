/* seagr_config.c: configuration defaults, ranges and rules (from the generated key table), and the CRC-protected slot images. */
#include <string.h>          /* memcpy */
#include "seagr_config.h"
#include "seagr_frame.h"     /* seagr_crc16 */
#include "seagr_util.h"      /* SEAGR_ROM, seagr_rom_copy */

static const seagr_config_field_t FIELDS[SEAGR_CONFIG_KEYS] SEAGR_ROM = SEAGR_CONFIG_FIELDS_INIT;
static const seagr_config_t DEFAULTS SEAGR_ROM = SEAGR_CONFIG_DEFAULTS_INIT;

/* A layout this firmware decodes: its id and data bytes (an older one holds the first keys only). */
typedef struct {
    uint16_t layout;
    uint8_t data_bytes;
} readable_layout_t;

static const readable_layout_t READABLE[SEAGR_CONFIG_READABLE_LAYOUTS] SEAGR_ROM = SEAGR_CONFIG_READABLE_INIT;

/* Fill cfg with the defaults. */
void seagr_config_defaults(seagr_config_t *cfg)
{
    seagr_rom_copy(cfg, &DEFAULTS, sizeof *cfg);
}

/* Row i of the key table (copied out of flash). */
static void row(uint8_t i, seagr_config_field_t *f)
{
    seagr_rom_copy(f, &FIELDS[i], sizeof *f);
}

/* Address of a key's value for servo `servo` (ignored for keys without a servo index). */
static uint8_t *where(seagr_config_t *cfg, const seagr_config_field_t *f, uint8_t servo)
{
    uint8_t *base = f->per_servo ? (uint8_t *)&cfg->servo[servo] : (uint8_t *)cfg;
    return base + f->offset;
}

/* The value stored at p. */
static int16_t load(const uint8_t *p, uint8_t kind)
{
    if (kind == SEAGR_CFG_U16) {
        uint16_t v;
        memcpy(&v, p, sizeof v);
        return (int16_t)v;
    }
    return kind == SEAGR_CFG_I8 ? (int16_t)(int8_t)*p : (int16_t)*p;
}

/* Store v (already range-checked) at p. */
static void store(uint8_t *p, uint8_t kind, int16_t v)
{
    if (kind == SEAGR_CFG_U16) {
        uint16_t u = (uint16_t)v;
        memcpy(p, &u, sizeof u);
    } else {
        *p = (uint8_t)v;
    }
}

/* True when lo <= v <= hi. */
static bool in_range(uint16_t v, uint16_t lo, uint16_t hi)
{
    return v >= lo && v <= hi;
}

/* True when the values agree with each other (the rules between keys that their ranges cannot say). */
static bool rules_hold(const seagr_config_t *cfg)
{
    /* clearing too-close must land inside the zone; leaving must stay within sonar range */
    if ((uint32_t)cfg->d_min_mm + cfg->hysteresis_mm >= cfg->d_max_mm ||
        (uint32_t)cfg->d_max_mm + cfg->hysteresis_mm > SEAGR_ZONE_REACH_MM) {
        return false;
    }
    for (uint8_t i = 0; i < SEAGR_SERVO_COUNT; i++) {
        const seagr_servo_cal_t *s = &cfg->servo[i];
        if (s->min_us >= s->max_us || !in_range(s->neutral_us, s->min_us, s->max_us) || s->direction == 0) {
            return false;
        }
    }
    return true;
}

/* True when every value is inside its range and the values agree with each other. */
bool seagr_config_valid(const seagr_config_t *cfg)
{
    seagr_config_field_t f;
    for (uint8_t i = 0; i < SEAGR_CONFIG_KEYS; i++) {
        row(i, &f);
        uint8_t n = f.per_servo ? (uint8_t)SEAGR_SERVO_COUNT : 1u;
        for (uint8_t s = 0; s < n; s++) {
            int16_t v = load(where((seagr_config_t *)cfg, &f, s), f.kind);
            if (v < f.min || v > f.max) {
                return false;
            }
        }
    }
    return rules_hold(cfg);
}

/* The table row of a key; false for an unknown key. */
static bool lookup(uint8_t key, seagr_config_field_t *f)
{
    for (uint8_t i = 0; i < SEAGR_CONFIG_KEYS; i++) {
        row(i, f);
        if (f->key == key) {
            return true;
        }
    }
    return false;
}

/* The table row of a key with a valid index; false for an unknown key or index. */
static bool find(uint8_t key, uint8_t index, seagr_config_field_t *f)
{
    return lookup(key, f) && (f->per_servo ? index < SEAGR_SERVO_COUNT : index == 0u);
}

/* Read one value; 0 or a seagr_nack_reason (bad_key). */
uint8_t seagr_config_get(const seagr_config_t *cfg, uint8_t key, uint8_t index, int16_t *value)
{
    seagr_config_field_t f;
    if (!find(key, index, &f)) {
        return SEAGR_NACK_REASON_BAD_KEY;
    }
    *value = load(where((seagr_config_t *)cfg, &f, index), f.kind);
    return 0;
}

/* Try one value in place: its range, then the rules between keys with it set (cfg is valid and only this
 * value changes, so they suffice); keep it when accepted and keep, else put the old value back.
 * 0 or a seagr_nack_reason (bad_key, bad_value). */
static uint8_t try_value(seagr_config_t *cfg, uint8_t key, uint8_t index, int16_t value, bool keep)
{
    seagr_config_field_t f;
    if (!find(key, index, &f)) {
        return SEAGR_NACK_REASON_BAD_KEY;
    }
    if (value < f.min || value > f.max) {
        return SEAGR_NACK_REASON_BAD_VALUE;
    }
    uint8_t *p = where(cfg, &f, index);
    int16_t was = load(p, f.kind);
    store(p, f.kind, value);
    bool ok = rules_hold(cfg);
    if (!ok || !keep) {
        store(p, f.kind, was);
    }
    return ok ? 0u : (uint8_t)SEAGR_NACK_REASON_BAD_VALUE;
}

/* Whether seagr_config_set would accept the value: 0 or its seagr_nack_reason; cfg as it was. */
uint8_t seagr_config_check(seagr_config_t *cfg, uint8_t key, uint8_t index, int16_t value)
{
    return try_value(cfg, key, index, value, false);
}

/* Change one value, all or nothing; 0 or a seagr_nack_reason (bad_key, bad_value). */
uint8_t seagr_config_set(seagr_config_t *cfg, uint8_t key, uint8_t index, int16_t value)
{
    return try_value(cfg, key, index, value, true);
}

/* Walk the data bytes in image order (keys in id order; each run of per-servo keys servo by servo), up to
 * len bytes: to_data copies cfg into data, otherwise data into cfg. */
static void walk(seagr_config_t *cfg, uint8_t *data, uint8_t len, bool to_data)
{
    uint8_t at = 0;
    seagr_config_field_t f;
    for (uint8_t i = 0; i < SEAGR_CONFIG_KEYS; i++) {
        row(i, &f);
        uint8_t first = i;
        uint8_t last = i;
        uint8_t servos = 1u;
        if (f.per_servo) {  /* the whole run of per-servo keys, servo by servo */
            seagr_config_field_t g;
            while (last + 1u < SEAGR_CONFIG_KEYS && (row((uint8_t)(last + 1u), &g), g.per_servo)) {
                last++;
            }
            servos = SEAGR_SERVO_COUNT;
            i = last;
        }
        for (uint8_t s = 0; s < servos; s++) {
            for (uint8_t k = first; k <= last; k++) {
                if (last != first) {
                    row(k, &f);  /* a run of keys; a lone key's row is in f already */
                }
                uint8_t width = f.kind == SEAGR_CFG_U16 ? 2u : 1u;
                if ((uint16_t)at + width > len) {
                    return;
                }
                uint8_t *p = where(cfg, &f, s);
                if (to_data) {
                    memcpy(&data[at], p, width);  /* little-endian on both the AVR and the PC */
                } else {
                    memcpy(p, &data[at], width);
                }
                at = (uint8_t)(at + width);
            }
        }
    }
}

/* Append the CRC (big-endian) of image[0..n) at image[n]. */
static void seal(uint8_t *image, uint8_t n)
{
    uint16_t crc = seagr_crc16(SEAGR_CRC_INIT, image, n);
    image[n] = (uint8_t)(crc >> 8);
    image[n + 1u] = (uint8_t)crc;
}

/* True when image[n..n+2) holds the CRC of image[0..n). */
static bool sealed(const uint8_t *image, uint8_t n)
{
    uint16_t crc = seagr_crc16(SEAGR_CRC_INIT, image, n);
    return image[n] == (uint8_t)(crc >> 8) && image[n + 1u] == (uint8_t)crc;
}

/* The slot image of cfg with sequence number seq. */
void seagr_config_to_image(const seagr_config_t *cfg, uint8_t seq, uint8_t image[SEAGR_CONFIG_IMAGE_BYTES])
{
    image[0] = SEAGR_CONFIG_MAGIC;
    image[1] = (uint8_t)SEAGR_CONFIG_LAYOUT;
    image[2] = (uint8_t)(SEAGR_CONFIG_LAYOUT >> 8);
    image[3] = seq;
    image[4] = SEAGR_CONFIG_DATA_BYTES;
    walk((seagr_config_t *)cfg, &image[SEAGR_CONFIG_HEADER_BYTES], SEAGR_CONFIG_DATA_BYTES, true);
    seal(image, SEAGR_CONFIG_HEADER_BYTES + SEAGR_CONFIG_DATA_BYTES);
}

/* Decode len data bytes over the defaults, and accept the result only when it is valid. */
static bool from_data(const uint8_t *data, uint8_t len, seagr_config_t *cfg)
{
    seagr_config_t next;
    seagr_config_defaults(&next);
    walk(&next, (uint8_t *)data, len, false);
    if (!seagr_config_valid(&next)) {
        return false;
    }
    *cfg = next;
    return true;
}

/* True when (layout, data_bytes) is this layout or an older one whose keys are our first ones. */
static bool readable(uint16_t layout, uint8_t data_bytes)
{
    for (uint8_t i = 0; i < SEAGR_CONFIG_READABLE_LAYOUTS; i++) {
        readable_layout_t r;
        seagr_rom_copy(&r, &READABLE[i], sizeof r);
        if (r.layout == layout && r.data_bytes == data_bytes) {
            return true;
        }
    }
    return false;
}

/* Decode a slot image of this layout, or of an older one over the defaults (the keys it has keep their
 * values); false (cfg untouched) when anything in it is wrong. */
bool seagr_config_from_image(const uint8_t image[SEAGR_CONFIG_IMAGE_BYTES], seagr_config_t *cfg)
{
    uint8_t n = image[4];
    if (image[0] != SEAGR_CONFIG_MAGIC || !readable((uint16_t)(image[1] | (uint16_t)image[2] << 8), n) ||
        !sealed(image, (uint8_t)(SEAGR_CONFIG_HEADER_BYTES + n))) {
        return false;
    }
    return from_data(&image[SEAGR_CONFIG_HEADER_BYTES], n, cfg);
}

/* Decode a firmware 1.0 image (keys it lacks take their defaults); false (cfg untouched) when it is not a valid one. */
bool seagr_config_from_legacy(const uint8_t image[SEAGR_CONFIG_LEGACY_IMAGE_BYTES], seagr_config_t *cfg)
{
    if (image[0] != SEAGR_CONFIG_MAGIC || image[1] != SEAGR_CONFIG_LEGACY_LAYOUT ||
        image[2] != SEAGR_CONFIG_LEGACY_DATA_BYTES || !sealed(image, 3u + SEAGR_CONFIG_LEGACY_DATA_BYTES)) {
        return false;
    }
    return from_data(&image[3], SEAGR_CONFIG_LEGACY_DATA_BYTES, cfg);
}
