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

/* A ping ended without a valid echo. */
static void miss(seagr_sonar_t *s, seagr_sonar_result_t *r)
{
    r->flags |= SEAGR_SONAR_READING;
    r->raw_mm = 0;
    if (s->misses < 255u) {
        s->misses++;
    }
    if (s->misses >= SEAGR_SONAR_STALE_MISSES) {
        s->count = 0;
        s->head = 0;
        s->filtered_mm = 0;
    }
    if (s->misses >= SEAGR_SONAR_FAULT_MISSES && s->fault == SEAGR_SONAR_OK) {
        s->fault = SEAGR_SONAR_NO_ECHO;
        r->flags |= SEAGR_SONAR_FAULT_RAISED;
    }
}

/* A ping ended with an echo of width_us. */
static void complete(seagr_sonar_t *s, uint32_t width_us, seagr_sonar_result_t *r)
{
    uint16_t mm = seagr_sonar_width_to_mm(width_us);
    if (mm < SEAGR_SONAR_MIN_MM || mm > SEAGR_SONAR_MAX_MM) {
        seagr_sat_inc(&s->timeouts);
        miss(s, r);
        return;
    }
    r->flags |= SEAGR_SONAR_READING;
    r->raw_mm = mm;
    s->misses = 0;
    s->window_mm[s->head] = mm;
    s->head = (uint8_t)((s->head + 1u) % SEAGR_SONAR_MEDIAN_N);
    if (s->count < SEAGR_SONAR_MEDIAN_N) {
        s->count++;
    }
    s->filtered_mm = median(s);
    if (s->fault != SEAGR_SONAR_OK) {
        s->fault = SEAGR_SONAR_OK;
        r->flags |= SEAGR_SONAR_RECOVERED;
    }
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

/* Trigger, time and filter pings; never blocks. */
seagr_sonar_result_t seagr_sonar_tick(seagr_sonar_t *s, uint32_t now_us)
{
    seagr_sonar_result_t r = {0, 0};
    if (s->waiting) {
        uint32_t rise_us = 0, fall_us = 0;
        uint8_t edges = hal_sonar_echo(&rise_us, &fall_us);
        if (edges & SEAGR_ECHO_FELL) {
            s->waiting = 0;
            complete(s, seagr_elapsed(fall_us, rise_us), &r);
        } else if ((edges & SEAGR_ECHO_ROSE) ? seagr_elapsed(now_us, rise_us) > SEAGR_SONAR_TIMEOUT_US
                                             : seagr_elapsed(now_us, s->ping_us) > SEAGR_SONAR_TIMEOUT_US) {
            s->waiting = 0;
            if (edges & SEAGR_ECHO_ROSE) {
                s->high = 1;
                s->high_since_us = rise_us;
            }
            seagr_sat_inc(&s->timeouts);
            miss(s, &r);
        }
        return r;
    }
    watch_line(s, now_us, &r);
    if (!seagr_reached(now_us, s->next_ping_us)) {
        return r;
    }
    s->next_ping_us = now_us + SEAGR_SONAR_PERIOD_US;
    if (s->high && s->fault != SEAGR_SONAR_STUCK) {
        return r; /* the last echo has not ended yet: skip this slot, never trigger into a high line */
    }
    hal_sonar_trigger(); /* while stuck, keep triggering: some clones release the line on the next trigger */
    s->ping_us = now_us;
    s->waiting = 1;
    s->high = 0;
    return r;
}
