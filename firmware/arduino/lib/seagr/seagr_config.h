/* seagr_config.h: the robot's configuration (generated struct, defaults and ranges), its consistency rules and its two-slot EEPROM images. */
#ifndef SEAGR_CONFIG_H
#define SEAGR_CONFIG_H

#include <stdbool.h>         /* bool */
#include <stdint.h>          /* uint16_t ... */
#include "seagr_hal.h"       /* SEAGR_SERVO_COUNT */
#include "seagr_protocol.h"  /* seagr_config_t, SEAGR_CONFIG_*, enum seagr_nack_reason, SEAGR_MUST_CHECK */

#ifdef __cplusplus
extern "C" {
#endif

#if SEAGR_EEPROM_SLOTS != 2
#error "seagr_config.h: two EEPROM slots expected"
#endif

/* EEPROM slot image (protocol/seagr.toml [eeprom]): magic, layout id (u16 LE), sequence number, data
 * length, data (every key in id order), CRC-16/CCITT-FALSE (big-endian) over all before it. Two slots;
 * the valid one with the newer sequence number wins, and a save always writes the other one, CRC last. */
#define SEAGR_CONFIG_MAGIC SEAGR_EEPROM_MAGIC
#define SEAGR_CONFIG_HEADER_BYTES SEAGR_EEPROM_HEADER_BYTES
#define SEAGR_CONFIG_IMAGE_BYTES (SEAGR_CONFIG_HEADER_BYTES + SEAGR_CONFIG_DATA_BYTES + SEAGR_CRC_BYTES)
#define SEAGR_CONFIG_SLOT_ADDR(slot) ((slot) ? SEAGR_EEPROM_SLOT1_ADDR : SEAGR_EEPROM_SLOT0_ADDR)
#define SEAGR_CONFIG_SLOTS SEAGR_EEPROM_SLOTS

/* The image of firmware 1.0 (magic, layout 1, 61 data bytes = keys 1-12, CRC): read only when
 * neither slot is valid, so a board updated from it keeps its calibration. */
#define SEAGR_CONFIG_LEGACY_ADDR SEAGR_EEPROM_LEGACY_ADDR
#define SEAGR_CONFIG_LEGACY_LAYOUT SEAGR_EEPROM_LEGACY_LAYOUT
#define SEAGR_CONFIG_LEGACY_DATA_BYTES SEAGR_EEPROM_LEGACY_DATA_BYTES
#define SEAGR_CONFIG_LEGACY_IMAGE_BYTES (3u + SEAGR_CONFIG_LEGACY_DATA_BYTES + SEAGR_CRC_BYTES)

/* Fill cfg with the defaults of protocol/seagr.toml. */
void seagr_config_defaults(seagr_config_t *cfg);

/* True when every value is inside its range and the values agree with each other. */
bool seagr_config_valid(const seagr_config_t *cfg);

/* Read one value; 0 or a seagr_nack_reason (bad_key). */
SEAGR_MUST_CHECK uint8_t seagr_config_get(const seagr_config_t *cfg, uint8_t key, uint8_t index, int16_t *value);

/* Whether seagr_config_set would accept the value: 0 or its seagr_nack_reason (bad_key, bad_value). The value
 * is tried in place; cfg is as it was on return. */
SEAGR_MUST_CHECK uint8_t seagr_config_check(seagr_config_t *cfg, uint8_t key, uint8_t index, int16_t value);

/* Change one value, all or nothing; 0 or a seagr_nack_reason (bad_key, bad_value). */
SEAGR_MUST_CHECK uint8_t seagr_config_set(seagr_config_t *cfg, uint8_t key, uint8_t index, int16_t value);

/* The slot image of cfg with sequence number seq. */
void seagr_config_to_image(const seagr_config_t *cfg, uint8_t seq, uint8_t image[SEAGR_CONFIG_IMAGE_BYTES]);

/* Decode a slot image of this layout, or of an older one whose keys are this one's first keys (the
 * others take their defaults); false (cfg untouched) for a wrong magic, layout, length, CRC or an invalid value. */
SEAGR_MUST_CHECK bool seagr_config_from_image(const uint8_t image[SEAGR_CONFIG_IMAGE_BYTES], seagr_config_t *cfg);

/* Decode a firmware 1.0 image (keys it lacks take their defaults); false (cfg untouched) when it is not a valid one. */
SEAGR_MUST_CHECK bool seagr_config_from_legacy(const uint8_t image[SEAGR_CONFIG_LEGACY_IMAGE_BYTES], seagr_config_t *cfg);

/* The sequence number of a slot image (valid only after seagr_config_from_image accepted it). */
static inline uint8_t seagr_config_image_seq(const uint8_t image[SEAGR_CONFIG_IMAGE_BYTES])
{
    return image[3];
}

#ifdef __cplusplus
}
#endif

#endif /* SEAGR_CONFIG_H */
