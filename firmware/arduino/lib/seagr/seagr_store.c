/* seagr_store.c: loading the configuration in force from its EEPROM slot and saving into the other one without blocking. */
#include "seagr_store.h"
#include "seagr_hal.h"       /* hal_eeprom_* */
#include "seagr_protocol.h"  /* SEAGR_NACK_REASON_EEPROM */

/* Read n EEPROM bytes from addr into s->image. */
static void read_image(seagr_store_t *s, uint16_t addr, uint8_t n)
{
    for (uint8_t i = 0; i < n; i++) {
        s->image[i] = hal_eeprom_read((uint16_t)(addr + i));
    }
}

/* The configuration in force at boot: the valid slot with the newer sequence number, else a firmware 1.0
 * image, else the defaults. */
bool seagr_store_load(seagr_store_t *s, seagr_config_t *cfg)
{
    *s = (seagr_store_t){0};
    bool found = false;
    for (uint8_t slot = 0; slot < SEAGR_CONFIG_SLOTS; slot++) {
        read_image(s, SEAGR_CONFIG_SLOT_ADDR(slot), SEAGR_CONFIG_IMAGE_BYTES);
        uint8_t seq = seagr_config_image_seq(s->image);
        if ((!found || (int8_t)(uint8_t)(seq - s->seq) > 0) && seagr_config_from_image(s->image, cfg)) {
            found = true;
            s->slot = slot;
            s->seq = seq;
        }
    }
    if (found) {
        return true;
    }
    read_image(s, SEAGR_CONFIG_LEGACY_ADDR, SEAGR_CONFIG_LEGACY_IMAGE_BYTES);
    if (seagr_config_from_legacy(s->image, cfg)) {
        return true;
    }
    seagr_config_defaults(cfg);
    return false;
}

/* Start saving cfg into the slot not in force. */
void seagr_store_begin(seagr_store_t *s, const seagr_config_t *cfg)
{
    seagr_config_to_image(cfg, (uint8_t)(s->seq + 1u), s->image);
    s->saving = 1;
    s->at = 0;
}

/* Write the pending image into the slot not in force, one byte per tick, only the bytes that differ,
 * in address order (the CRC last); then verify and make it the slot in force. A reset before the
 * last byte leaves this slot invalid and the other one in force. */
bool seagr_store_step(seagr_store_t *s, uint8_t *reason)
{
    if (!s->saving || !hal_eeprom_ready()) {
        return false;
    }
    uint16_t base = SEAGR_CONFIG_SLOT_ADDR(s->slot ^ 1u);
    while (s->at < SEAGR_CONFIG_IMAGE_BYTES && hal_eeprom_read((uint16_t)(base + s->at)) == s->image[s->at]) {
        s->at++;
    }
    if (s->at < SEAGR_CONFIG_IMAGE_BYTES) {
        hal_eeprom_write((uint16_t)(base + s->at), s->image[s->at]);
        s->at++;
        return false;
    }
    *reason = 0;
    for (uint8_t i = 0; i < SEAGR_CONFIG_IMAGE_BYTES; i++) {
        if (hal_eeprom_read((uint16_t)(base + i)) != s->image[i]) {
            *reason = SEAGR_NACK_REASON_EEPROM;
        }
    }
    s->saving = 0;
    if (*reason == 0u) {
        s->slot ^= 1u;
        s->seq = seagr_config_image_seq(s->image);
    }
    return true;
}
