/* sim_model.h: the world both simulators put in front of the board: the sonar target (still or walking) and the HC-SR04's echo timing. */
#ifndef SIM_MODEL_H
#define SIM_MODEL_H

#include <stdint.h>  /* uint64_t, uint32_t */

/* HC-SR04, as both simulators model it: a TRIG pulse of at least SIM_TRIG_MIN_US starts a ping; ECHO rises
 * SIM_ECHO_DELAY_US after TRIG's falling edge (the 40 kHz burst) and stays high 5.8 us per mm of distance
 * (58 us per cm, round trip), rounded to the microsecond; with nothing in range (0 mm: nobody, or beyond
 * SIM_RANGE_MAX_MM) it stays high SIM_EMPTY_ECHO_US, as a real module answers an empty room. Only the fault
 * `noecho` (a dead or unplugged sensor) gives no echo at all. */
#define SIM_TRIG_MIN_US 10u
#define SIM_ECHO_DELAY_US 400u
#define SIM_ECHO_US_PER_MM 5.8
#define SIM_RANGE_MAX_MM 4000.0
#define SIM_EMPTY_ECHO_US 38000u

/* Sonar faults: none, no echo ever (the echo wire cut), echo line stuck high. */
#define SIM_FAULT_NONE 0
#define SIM_FAULT_NOECHO 1
#define SIM_FAULT_STUCK 2

/* The sonar's target: at mm, or walking linearly from from_mm to to_mm over [start_us, start_us + dur_us]. */
typedef struct sim_target {
    double mm;
    double from_mm, to_mm;
    uint64_t start_us, dur_us;
    int walking;
} sim_target_t;

/* Put the target at mm from now on (a walk in progress ends). */
void sim_target_set(sim_target_t *t, double mm);

/* Walk the target from where it is at now_us to mm over dur_us (0: at once). */
void sim_target_walk(sim_target_t *t, double mm, uint64_t dur_us, uint64_t now_us);

/* The target's distance at now_us; a walk that has ended leaves the target at its end (walking = 0). */
double sim_target_at(sim_target_t *t, uint64_t now_us);

/* The echo's width in us for a target at mm (SIM_EMPTY_ECHO_US when nothing is in range). */
uint32_t sim_echo_width_us(double mm);

#endif /* SIM_MODEL_H */
