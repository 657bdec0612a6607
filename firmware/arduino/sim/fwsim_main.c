/* fwsim_main.c: seagr-fwsim, the firmware core on the simulated board behind a pty that seagr-host opens like a serial port; the process contract is sim_contract.c's. */
#define _DEFAULT_SOURCE
#include <errno.h>     /* errno */
#include <poll.h>      /* poll */
#include <stdio.h>     /* fprintf */
#include <stdlib.h>    /* exit */
#include <string.h>    /* memmove */
#include <time.h>      /* clock_gettime */
#include <unistd.h>    /* read, write */
#include "seagr_protocol.h"  /* SEAGR_SERVO_PERIOD_US */
#include "sim_api.h"
#include "sim_contract.h"

#define NAME "seagr-fwsim"
#define TICK_US 100u
#define FAST_CHUNK_US 20000u
#define STEP_US 200u          /* the target is traced this often, as seagr-simavr's pump does */

/* One servo channel's pulses for `stats`: the width in effect since since_us, and what was seen. */
struct servo_stats {
    uint64_t since_us;
    uint32_t us;
    uint32_t pulses;
    int min_us, max_us;
};

static uint64_t start_sim_us;        /* simulated time of the board's latest start: t = 0 */
static uint64_t walk_end_us;         /* a walk is in progress until then */
static uint64_t uart_rx_bytes, uart_tx_bytes;
static struct servo_stats servo[SIM_SERVOS];

/* Milliseconds of simulated time since the board's latest start. */
static double now_ms(void)
{
    return (double)(sim_now_us() - start_sim_us) / 1000.0;
}

/* The contract's world commands on the simulated board. */
static void apply(const sim_command_t *c)
{
    switch (c->kind) {
    case SIM_CMD_DISTANCE:
        sim_set_distance_mm(c->mm);
        walk_end_us = 0;
        break;
    case SIM_CMD_WALK:
        sim_walk_mm(c->mm, c->duration_ms);
        walk_end_us = sim_now_us() + (uint64_t)c->duration_ms * 1000u;
        break;
    case SIM_CMD_FAULT:
        sim_set_fault(c->fault);
        break;
    case SIM_CMD_ESTOP:
        sim_set_estop_closed(c->estop_closed);
        break;
    default:
        break;
    }
}

/* The target's trace line, if it moved. */
static void trace_target(void)
{
    sim_trace_target(now_ms(), sim_distance_mm(), sim_now_us() < walk_end_us);
}

/* Servo periods with a pulse on a channel from since_us up to (not including) t_us. */
static uint32_t periods_until(const struct servo_stats *s, uint64_t t_us)
{
    if (s->us == 0u || t_us <= s->since_us) {
        return 0u;
    }
    return (uint32_t)((t_us - s->since_us + SEAGR_SERVO_PERIOD_US - 1u) / SEAGR_SERVO_PERIOD_US);
}

/* A pulse width change from the HAL's log: count the periods of the old width, trace the new one. */
static void servo_changed(const sim_servo_event_t *ev)
{
    if (ev->channel >= SIM_SERVOS) {
        return;
    }
    struct servo_stats *s = &servo[ev->channel];
    s->pulses += periods_until(s, ev->t_us);
    s->since_us = ev->t_us;
    s->us = ev->pulse_us;
    if (ev->pulse_us != 0u) {
        if (s->min_us == 0 || (int)ev->pulse_us < s->min_us) {
            s->min_us = (int)ev->pulse_us;
        }
        if ((int)ev->pulse_us > s->max_us) {
            s->max_us = (int)ev->pulse_us;
        }
    }
    uint64_t t = ev->t_us > start_sim_us ? ev->t_us - start_sim_us : 0u;
    sim_trace_servo((double)t / 1000.0, ev->channel, ev->pulse_us);
}

/* Empty the HAL's servo log into the stats and the trace. */
static void drain_servo_log(void)
{
    sim_servo_event_t ev[64];
    size_t n;
    while ((n = sim_servo_log(ev, 64)) > 0) {
        for (size_t i = 0; i < n; i++) {
            servo_changed(&ev[i]);
        }
    }
}

/* The contract's common figures. */
static void fill_stats(sim_stats_t *st)
{
    st->sim_ms = now_ms();
    st->sonar_pings = sim_triggers();
    st->sonar_echoes = sim_echoes();
    st->uart_rx_bytes = uart_rx_bytes;
    st->uart_tx_bytes = uart_tx_bytes;
    for (int ch = 0; ch < SIM_SERVOS; ch++) {
        st->servo_pulses[ch] = servo[ch].pulses + periods_until(&servo[ch], sim_now_us() + 1u);
        st->servo_min_us[ch] = servo[ch].min_us;
        st->servo_max_us[ch] = servo[ch].max_us;
    }
}

/* seagr-fwsim's own figures: the HAL's problem counters (sim_api.h). */
static void print_extra_stats(void)
{
    static const char *const names[] = {"problem_servo_out_of_range", "problem_eeprom_write_busy",
                                        "problem_trigger_too_soon", "problem_rx_overrun",
                                        "problem_refused_transition", "problem_log_full"};
    for (uint32_t i = 0; i < 6u; i++) {
        sim_stat(names[i], "%u", sim_problem(i));
    }
    sim_stat("gate_state", "%u", sim_gate_state());
}

/* Monotonic wall clock in microseconds. */
static uint64_t wall_us(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint64_t)ts.tv_sec * 1000000u + (uint64_t)ts.tv_nsec / 1000u;
}

/* Power the board on (first start, the loop as --estop) or reset it (a later open, the world as it is), as the
 * Uno's DTR does. */
static void start_board(int powered)
{
    if (!powered) {
        sim_set_estop_closed(sim_contract_options()->estop_closed); /* before the core boots: it may read the loop */
        sim_power_on(0u, TICK_US);
    } else {
        drain_servo_log();
        sim_reset();
    }
    start_sim_us = sim_now_us();
    sim_board_started();
}

/* Run the board up to target_us of simulated time, stopping at each scenario command's time. */
static void run_until(uint64_t target_us)
{
    while (sim_now_us() + TICK_US <= target_us && !sim_contract_done()) {
        uint64_t until = target_us, at_us;
        if (sim_scenario_next_us(&at_us)) {
            uint64_t at = start_sim_us + at_us;
            if (at <= sim_now_us()) {
                sim_scenario_run_due(now_ms());
                continue;
            }
            if (at < until) {
                until = at;
            }
        }
        uint64_t step = until - sim_now_us() < TICK_US ? TICK_US : until - sim_now_us();
        sim_advance_us(step < STEP_US ? step : STEP_US);
        drain_servo_log();
        trace_target();
    }
}

int main(int argc, char **argv)
{
    sim_options_t opt;
    sim_options_init(&opt);
    for (int i = 1; i < argc; i++) {
        if (!sim_options_take(&opt, NAME, argc, argv, &i)) {
            fprintf(stderr, "usage: " NAME " " SIM_OPTIONS_USAGE "\nunknown argument: %s\n", argv[i]);
            exit(2);
        }
    }
    static const sim_program_t program = {NAME, apply, fill_stats, print_extra_stats, trace_target};
    sim_contract_init(&program, &opt);
    int master = sim_pty_open();

    int running = 0, powered = 0;
    uint64_t base_sim_us = 0, base_wall_us = 0;
    static uint8_t out[65536];
    size_t out_len = 0;
    while (!sim_contract_done()) {
        enum sim_board_action act = sim_pty_update();
        if (act == SIM_BOARD_START) {
            start_board(powered);
            powered = running = 1;
            base_sim_us = sim_now_us();
            base_wall_us = wall_us();
            out_len = 0;
        } else if (act == SIM_BOARD_HOLD) {
            running = 0; /* client gone: held until the next open resets the board */
        }
        if (!running) {
            sim_wait_held();
            continue;
        }
        struct pollfd fds[2];
        nfds_t nfds = 0;
        if (sim_pty_client()) {
            fds[nfds++] = (struct pollfd){master, (short)(POLLIN | (out_len ? POLLOUT : 0)), 0};
        }
        if (sim_control_fd() >= 0) {
            fds[nfds++] = (struct pollfd){sim_control_fd(), POLLIN, 0};
        }
        if (poll(fds, nfds, opt.speed == 0.0 ? 0 : 1) < 0 && errno != EINTR) {
            break;
        }
        if (sim_pty_client()) {
            uint8_t buf[4096];
            ssize_t n = read(master, buf, sizeof buf);
            if (n > 0) {
                uart_rx_bytes += sim_feed(buf, (size_t)n);
            }
        }
        sim_control_pump(1);
        if (opt.speed == 0.0) {
            run_until(sim_now_us() + FAST_CHUNK_US);
        } else {
            run_until(base_sim_us + (uint64_t)((double)(wall_us() - base_wall_us) * opt.speed));
        }
        if (out_len < sizeof out) {
            size_t n = sim_read(out + out_len, sizeof out - out_len);
            out_len += n;
            uart_tx_bytes += n;
        }
        if (out_len && sim_pty_client()) {
            ssize_t n = write(master, out, out_len);
            if (n > 0) {
                memmove(out, out + n, out_len - (size_t)n);
                out_len -= (size_t)n;
            }
        } else {
            out_len = 0; /* nobody listening: bytes on an unconnected wire are lost */
        }
    }
    drain_servo_log();
    sim_print_stats();
    close(master);
    return 0;
}
