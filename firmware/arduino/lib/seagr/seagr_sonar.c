/* seagr_sonar.c: HC-SR04 driver logic over the HAL's INT0 edge timestamps: scheduling, timeouts, median, faults. */
#include "seagr_sonar.h"
#include "seagr_hal.h"   /* hal_sonar_trigger, hal_sonar_echo, hal_sonar_echo_level */
#include "seagr_util.h"  /* seagr_reached, seagr_elapsed, seagr_sat_inc */

/* Reset; the first ping goes out one period after now_us. */
void seagr_sonar_init(seagr_sonar_t *s, uint32_t now_us)
{
    *s = (seagr_sonar_t){0};
    s->next_ping_us = now_us + SEAGR_SONAR_PERIOD_US; /* a ping of the previous run (before a reset) may still echo */
}

/* Distance in mm for an echo pulse width (58 us per cm of distance: sound's round trip). */
uint16_t seagr_sonar_width_to_mm(uint32_t width_us)
{
    if (width_us > 65535u) {
        return 0xFFFFu;
    }
    return (uint16_t)((width_us * 10u + 29u) / 58u);
}

/* Median of the window (insertion sort of a copy; n <= 5). */
static uint16_t median(const seagr_sonar_t *s)
{
    uint16_t v[SEAGR_SONAR_MEDIAN_N];
    for (uint8_t i = 0; i < s->count; i++) {
        uint16_t x = s->window_mm[i];
        uint8_t j = i;
        while (j > 0u && v[j - 1u] > x) {
            v[j] = v[j - 1u];
            j--;
        }
        v[j] = x;
    }
    return s->count ? v[s->count / 2u] : 0u;
}

/* A ping ended without a distance: forget the median after SEAGR_SONAR_STALE_MISSES of them in a row. */
static void absent(seagr_sonar_t *s, seagr_sonar_result_t *r)
{
    r->flags |= SEAGR_SONAR_READING;
    r->raw_mm = 0;
    if (s->absent < 255u) {
        s->absent++;
    }
    if (s->absent >= SEAGR_SONAR_STALE_MISSES) {
        s->count = 0;
        s->head = 0;
        s->filtered_mm = 0;
    }
}

/* An echo came back (a distance or nobody in range): the sensor works, a fault ends. */
static void echoed(seagr_sonar_t *s, seagr_sonar_result_t *r)
{
    s->misses = 0;
    if (s->fault != SEAGR_SONAR_OK) {
        s->fault = SEAGR_SONAR_OK;
        r->flags |= SEAGR_SONAR_RECOVERED;
    }
}

/* A ping whose echo never rose. */
static void miss(seagr_sonar_t *s, seagr_sonar_result_t *r)
{
    seagr_sat_inc(&s->timeouts);
    absent(s, r);
    if (s->misses < 255u) {
        s->misses++;
    }
    if (s->misses >= SEAGR_SONAR_FAULT_MISSES && s->fault == SEAGR_SONAR_OK) {
        s->fault = SEAGR_SONAR_NO_ECHO;
        r->flags |= SEAGR_SONAR_FAULT_RAISED;
    }
}

/* The echo was longer than the range (still high SEAGR_SONAR_TIMEOUT_US after it rose, or beyond
 * SEAGR_SONAR_MAX_MM): a valid reading, nobody in range. */
static void nobody(seagr_sonar_t *s, seagr_sonar_result_t *r)
{
    absent(s, r);
    r->flags |= SEAGR_SONAR_NOBODY;
    echoed(s, r);
}

/* A ping ended with an echo of width_us. */
static void complete(seagr_sonar_t *s, uint32_t width_us, seagr_sonar_result_t *r)
{
    uint16_t mm = seagr_sonar_width_to_mm(width_us);
    if (mm < SEAGR_SONAR_MIN_MM) {
        seagr_sat_inc(&s->timeouts);  /* no distance, but the echo rose: not a miss (no_echo counts only those) */
        absent(s, r);
        return;
    }
    if (mm > SEAGR_SONAR_MAX_MM) {
        nobody(s, r);
        return;
    }
    r->flags |= SEAGR_SONAR_READING;
    r->raw_mm = mm;
    s->absent = 0;
    s->window_mm[s->head] = mm;
    s->head = (uint8_t)((s->head + 1u) % SEAGR_SONAR_MEDIAN_N);
    if (s->count < SEAGR_SONAR_MEDIAN_N) {
        s->count++;
    }
    s->filtered_mm = median(s);
    echoed(s, r);
}

/* Track how long the echo line has been high; raise the stuck fault past SEAGR_SONAR_STUCK_US. */
static void watch_line(seagr_sonar_t *s, uint32_t now_us, seagr_sonar_result_t *r)
{
    if (!hal_sonar_echo_level()) {
        s->high = 0;
        return;
    }
    if (!s->high) {
        s->high = 1;
        s->high_since_us = now_us;
    } else if (seagr_elapsed(now_us, s->high_since_us) > SEAGR_SONAR_STUCK_US && s->fault != SEAGR_SONAR_STUCK) {
        s->fault = SEAGR_SONAR_STUCK;
        seagr_sat_inc(&s->stuck);
        s->count = 0;
        s->head = 0;
        s->filtered_mm = 0;
        r->flags |= SEAGR_SONAR_FAULT_RAISED;
    }
}

/* Trigger, time and filter pings; never blocks. The next trigger waits for the echo line to fall (a
 * nobody-in-range echo lasts ~38 ms, longer than the period): it goes out at the first tick after both. */
seagr_sonar_result_t seagr_sonar_tick(seagr_sonar_t *s, uint32_t now_us)
{
    seagr_sonar_result_t r = {0, 0};
    if (s->waiting) {
        uint32_t rise_us = 0, fall_us = 0;
        uint8_t edges = hal_sonar_echo(&rise_us, &fall_us);
        if (edges & SEAGR_ECHO_FELL) {
            s->waiting = 0;
            complete(s, seagr_elapsed(fall_us, rise_us), &r);
        } else if (edges & SEAGR_ECHO_ROSE) {
            if (seagr_elapsed(now_us, rise_us) > SEAGR_SONAR_TIMEOUT_US) {
                s->waiting = 0;
                s->high = 1;  /* the echo is still high: the line watch times it from its rise */
                s->high_since_us = rise_us;
                nobody(s, &r);
            }
        } else if (seagr_elapsed(now_us, s->ping_us) > SEAGR_SONAR_TIMEOUT_US) {
            s->waiting = 0;
            miss(s, &r);
        }
        return r;
    }
    watch_line(s, now_us, &r);
    if (!seagr_reached(now_us, s->next_ping_us)) {
        return r;
    }
    if (s->high && s->fault != SEAGR_SONAR_STUCK) {
        return r; /* the last echo has not ended yet: never trigger into a high line, wait for it to fall */
    }
    s->next_ping_us = now_us + SEAGR_SONAR_PERIOD_US;
    hal_sonar_trigger(); /* while stuck, keep triggering: some clones release the line on the next trigger */
    s->ping_us = now_us;
    s->waiting = 1;
    s->high = 0;
    return r;
}
