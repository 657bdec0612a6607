/* sim_model.c: the sonar target and the HC-SR04 echo timing shared by seagr-fwsim (sim_hal.c) and seagr-simavr. */
#include "sim_model.h"

/* Put the target at mm from now on. */
void sim_target_set(sim_target_t *t, double mm)
{
    t->walking = 0;
    t->mm = mm;
}

/* Start a linear walk from the target's distance now to mm over dur_us. */
void sim_target_walk(sim_target_t *t, double mm, uint64_t dur_us, uint64_t now_us)
{
    t->from_mm = sim_target_at(t, now_us);
    t->to_mm = mm;
    t->start_us = now_us;
    t->dur_us = dur_us;
    t->walking = dur_us > 0u;
    t->mm = t->walking ? t->from_mm : mm;
}

/* The distance at now_us, following a walk in progress; an ended walk settles at its end. */
double sim_target_at(sim_target_t *t, uint64_t now_us)
{
    if (!t->walking) {
        return t->mm;
    }
    if (now_us >= t->start_us + t->dur_us) {
        t->walking = 0;
        t->mm = t->to_mm;
        return t->mm;
    }
    double f = (double)(now_us - t->start_us) / (double)t->dur_us;
    t->mm = t->from_mm + (t->to_mm - t->from_mm) * f;
    return t->mm;
}

/* The echo's width for a target at mm (5.8 us per mm, rounded); nothing in range: the out-of-range pulse. */
uint32_t sim_echo_width_us(double mm)
{
    if (mm <= 0.0 || mm > SIM_RANGE_MAX_MM) {
        return SIM_EMPTY_ECHO_US;
    }
    return (uint32_t)(mm * SIM_ECHO_US_PER_MM + 0.5);
}
