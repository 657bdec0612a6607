/* seagr_util.h: wrap-safe clock comparisons, saturating counters, Q1.15 scaling and flash-resident tables for the core. */
#ifndef SEAGR_UTIL_H
#define SEAGR_UTIL_H

#include <stdbool.h>  /* bool */
#include <stdint.h>   /* uint32_t ... */
#include <string.h>   /* memcpy */

#if defined(__AVR__)
#include <avr/pgmspace.h>  /* PROGMEM, memcpy_P: const tables stay in flash, not in the 2 KiB of SRAM */
#define SEAGR_ROM PROGMEM
#define seagr_rom_copy(dst, src, n) memcpy_P((dst), (src), (n))
#else
#define SEAGR_ROM
#define seagr_rom_copy(dst, src, n) memcpy((dst), (src), (n))
#endif

/* True once now has reached deadline on a wrapping 32-bit clock (valid within 2^31 ticks). */
static inline bool seagr_reached(uint32_t now, uint32_t deadline)
{
    return (int32_t)(now - deadline) >= 0;
}

/* Ticks from since to now on a wrapping 32-bit clock. */
static inline uint32_t seagr_elapsed(uint32_t now, uint32_t since)
{
    return now - since;
}

/* Add one to a counter that stops at 65535. */
static inline void seagr_sat_inc(uint16_t *counter)
{
    if (*counter != 0xFFFFu) {
        (*counter)++;
    }
}

/* a * q / 32768 for a Q1.15 factor q (0..32768), exact, without 64-bit arithmetic. */
static inline uint32_t seagr_mul_q15(uint32_t a, uint16_t q)
{
    return (a >> 15) * q + (((a & 0x7FFFu) * q) >> 15);
}

#endif /* SEAGR_UTIL_H */
