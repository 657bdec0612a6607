/* seagr_store.h: the configuration's two EEPROM slots: the one in force at boot, and a save written one byte per tick. */
#ifndef SEAGR_STORE_H
#define SEAGR_STORE_H

#include <stdbool.h>        /* bool */
#include <stdint.h>         /* uint8_t */
#include "seagr_config.h"   /* seagr_config_t, SEAGR_CONFIG_IMAGE_BYTES */

#ifdef __cplusplus
extern "C" {
#endif

/* The store's state (the core reads saving; only seagr_store.c writes it). */
typedef struct seagr_store {
    uint8_t saving;   /* a save is writing image[at...] into the slot not in force */
    uint8_t at;       /* the next image byte to compare and write */
    uint8_t slot;     /* the slot holding the configuration in force (or the one to keep) */
    uint8_t seq;      /* its sequence number */
    uint8_t image[SEAGR_CONFIG_IMAGE_BYTES];  /* the image being saved (at boot: each image read) */
} seagr_store_t;

/* Reset the store and load the configuration in force into cfg: the valid slot with the newer
 * sequence number, else a firmware 1.0 image. Returns false when neither was found (cfg then holds
 * the defaults). */
bool seagr_store_load(seagr_store_t *s, seagr_config_t *cfg);

/* Start saving cfg into the slot not in force (the caller checked no save is running). */
void seagr_store_begin(seagr_store_t *s, const seagr_config_t *cfg);

/* One tick of a running save: write the next byte that differs when the EEPROM is ready; after the
 * last, verify and put the slot in force. Returns true when the save ended this tick, with *reason 0
 * (saved) or SEAGR_NACK_REASON_EEPROM (it did not read back right; the old slot stays in force). */
bool seagr_store_step(seagr_store_t *s, uint8_t *reason);

#ifdef __cplusplus
}
#endif

#endif /* SEAGR_STORE_H */
