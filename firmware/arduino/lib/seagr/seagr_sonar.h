/* seagr_sonar.h: HC-SR04 ping scheduling, echo timing, a 5-reading median, "nobody in range" and no-echo / stuck-high fault handling. */
#ifndef SEAGR_SONAR_H
#define SEAGR_SONAR_H

#include <stdbool.h>  /* bool */
#include <stdint.h>   /* uint32_t ... */

#ifdef __cplusplus
extern "C" {
#endif

#define SEAGR_SONAR_PERIOD_US 35000u   /* trigger spacing: >= 30 ms so old echoes die out; two pings < 100 ms */
#define SEAGR_SONAR_TIMEOUT_US 25000u  /* no rise this long after a trigger: a miss; high this long: nobody in range (> 4.3 m) */
#define SEAGR_SONAR_STUCK_US 60000u    /* echo line high this long: stuck (a real nobody-in-range echo lasts ~38 ms) */
#define SEAGR_SONAR_MEDIAN_N 5u        /* valid readings in the median */
#define SEAGR_SONAR_STALE_MISSES 3u    /* consecutive pings without a distance (miss or nobody) that empty the median */
#define SEAGR_SONAR_FAULT_MISSES 25u   /* consecutive misses (~0.9 s) that raise the no-echo fault */
#define SEAGR_SONAR_MIN_MM 20u         /* shortest distance the HC-SR04 measures */
#define SEAGR_SONAR_MAX_MM 4000u       /* longest distance trusted */

/* Fault kinds, as EVENT sensor_fault's detail. */
#define SEAGR_SONAR_OK 0u
#define SEAGR_SONAR_NO_ECHO 1u
#define SEAGR_SONAR_STUCK 2u

/* What one tick produced (bits of seagr_sonar_result_t.flags). */
#define SEAGR_SONAR_READING 1u       /* a ping finished: raw_mm is its distance, 0 for a miss or nobody in range */
#define SEAGR_SONAR_FAULT_RAISED 2u  /* fault became (or changed to) no-echo or stuck */
#define SEAGR_SONAR_RECOVERED 4u     /* an echo (a distance or nobody in range) after a fault */
#define SEAGR_SONAR_NOBODY 8u        /* with READING: the echo came back longer than the range: nobody in range */

typedef struct seagr_sonar_result {
    uint8_t flags;
    uint16_t raw_mm;
} seagr_sonar_result_t;

/* Sonar state: the ping in flight, the line-high watch and the median window. */
typedef struct seagr_sonar {
    uint32_t next_ping_us;
    uint32_t ping_us;
    uint32_t high_since_us;
    uint8_t waiting;   /* a trigger was sent, its echo not yet complete */
    uint8_t high;      /* the echo line has been seen high since high_since_us */
    uint8_t fault;     /* SEAGR_SONAR_OK, _NO_ECHO or _STUCK */
    uint8_t misses;    /* consecutive pings whose echo never rose */
    uint8_t absent;    /* consecutive pings without a distance (misses, too-short echoes, nobody in range) */
    uint8_t count;     /* readings in window */
    uint8_t head;      /* next slot in window */
    uint16_t window_mm[SEAGR_SONAR_MEDIAN_N];
    uint16_t filtered_mm;  /* median of the window, 0 when empty */
    uint16_t timeouts;     /* pings without a valid echo: it never rose, or was shorter than SEAGR_SONAR_MIN_MM (saturating) */
    uint16_t stuck;        /* stuck-high episodes (saturating) */
} seagr_sonar_t;

/* Reset; the first ping goes out one period after now_us. */
void seagr_sonar_init(seagr_sonar_t *s, uint32_t now_us);

/* Trigger, time and filter pings; never blocks. */
seagr_sonar_result_t seagr_sonar_tick(seagr_sonar_t *s, uint32_t now_us);

/* Distance in mm for an echo pulse width (58 us per cm of distance: sound's round trip). */
uint16_t seagr_sonar_width_to_mm(uint32_t width_us);

#ifdef __cplusplus
}
#endif

#endif /* SEAGR_SONAR_H */
