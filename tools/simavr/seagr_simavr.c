/* seagr_simavr.c: runs the real SEAGR AVR firmware on simavr with a simulated HC-SR04, servo pulse recorder and a pty for the host. */
#define _GNU_SOURCE
#include <errno.h>
#include <stdarg.h>
#include <fcntl.h>
#include <math.h>
#include <poll.h>
#include <pty.h>             /* openpty */
#include <signal.h>
#include <stdbool.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include <sim_avr.h>         /* avr_t, avr_run, avr_reset */
#include <sim_elf.h>         /* elf_read_firmware */
#include <sim_io.h>          /* avr_io_getirq, avr_register_io_write */
#include <sim_irq.h>         /* avr_raise_irq, avr_irq_register_notify */
#include <sim_cycle_timers.h> /* avr_cycle_timer_register_usec */
#include <avr_ioport.h>      /* AVR_IOCTL_IOPORT_GETIRQ */
#include <avr_uart.h>        /* AVR_IOCTL_UART_GETIRQ, UART_IRQ_*, flags */

#define MCU_HZ 16000000.0
#define SERVO_COUNT 6
#define SERVO_OFF_US 45000      /* no pulse for this long: the channel is off */
#define PUMP_US 200             /* host I/O, scenario and pacing every 200 us of simulated time */
#define ECHO_DELAY_US 400       /* HC-SR04: trigger end to echo rise (the 40 kHz burst) */
#define ECHO_US_PER_MM 5.8      /* 58 us per cm, round trip */
#define RANGE_MAX_MM 4000.0
#define TRIG_MIN_US 10.0
#define RX_FIFO_BYTES 4096
#define MAX_EVENTS 4096
#define LINE_BYTES 256
#define GPIOR0_ADDR 0x3E        /* data-space address of GPIOR0: main.cpp writes it on every loop() */
#define UCSR0B_ADDR 0xC1
#define RXEN0_BIT 4
#define SPL_ADDR 0x5D
#define SPH_ADDR 0x5E
#define SRAM_START 0x100
#define PIND_ADDR 0x29
#define TIFR1_ADDR 0x36         /* data-space address of TIFR1: write 1 to clear a flag */
#define ESTOP_BIT 7             /* D7 = PD7: the e-stop loop, a normally-closed button to GND */
#define UART_BYTE_CYCLES 1360   /* 10 bits at 117647 Bd (UBRR 16 with U2X, as the firmware sets it) */
#define UART_LOG_BYTES 128      /* --trace-uart prints at most this many bytes of a frame */

enum fault { FAULT_NONE, FAULT_NOECHO, FAULT_STUCK };

/* Command-line options of the shared simulator process contract. */
struct options {
    const char *elf_path;
    const char *scenario_path;
    double speed;
    bool reset_on_open;
    bool trace;
    bool trace_uart;
    bool estop_closed;          /* --estop: the loop's state at every (re)start */
};

/* A scenario line: a command applied when simulated time reaches t_ms. */
struct event {
    double t_ms;
    char cmd[LINE_BYTES];
};

/* One servo pin: its port and bit, the last edge and the widths seen. */
struct servo {
    char port;
    uint8_t bit;
    uint8_t level;
    avr_cycle_count_t rise_cycle;
    avr_cycle_count_t last_pulse_cycle;
    int reported_us;            /* last width printed by --trace, 0 = off */
    int last_us;
    int min_us, max_us;
    uint32_t pulses;
};

static struct options opt = { "build/avr/seagr.elf", NULL, 1.0, true, false, false, true };
static avr_t *avr;
static volatile sig_atomic_t stop_requested;
static bool quit_requested;
static int exit_code;

/* Simulated time: t = 0 of the scenario is the firmware's latest (re)start. The AVR runs only while
 * `running`: held in reset until a client opens the pty, and again after it closes (reset on open). */
static bool started;
static bool running;
static avr_cycle_count_t t0_cycle;
static struct timespec wall_t0;
static avr_cycle_count_t next_pump_cycle;

/* The pty and the host link. */
static int pty_master = -1;
static char pty_path[256];
static bool client_open;
static uint8_t rx_fifo[RX_FIFO_BYTES];
static size_t rx_head, rx_tail;
static bool uart_xon = true;
static uint64_t uart_rx_bytes, uart_tx_bytes, uart_tx_dropped;
static uint32_t resets;

/* --trace-uart: one frame in each direction being collected up to its 0x00, with its wire times. */
struct uart_log {
    uint8_t bytes[UART_LOG_BYTES];
    size_t len;
    avr_cycle_count_t start_cycle;
};
static struct uart_log rx_log, tx_log;
static avr_cycle_count_t rx_wire_free_cycle;

/* Control input. */
static struct event events[MAX_EVENTS];
static size_t event_count, event_next;
static char stdin_line[LINE_BYTES];
static size_t stdin_len;
static bool stdin_open = true;

/* The HC-SR04 model. */
static double dist_mm;
static double walk_from_mm, walk_to_mm;
static avr_cycle_count_t walk_start_cycle, walk_cycles;
static bool walking;
static double dist_reported_mm;
static enum fault fault = FAULT_NONE;
static uint8_t trig_level;
static avr_cycle_count_t trig_rise_cycle;
static bool echo_busy;
static uint32_t echo_width_us;
static avr_irq_t *echo_irq;
static uint64_t sonar_pings, sonar_echoes;
static double trig_min_us, trig_max_us;  /* TRIG pulse widths seen */

/* The e-stop loop on D7: closed = the button holds the pin at GND, open = the pull-up reads high. */
static bool estop_closed = true;

/* Servo recorder, in the order of enum seagr_servo. */
static struct servo servos[SERVO_COUNT] = {
    { 'B', 1, 0, 0, 0, 0, 0, 0, 0, 0 },  /* head D9 */
    { 'B', 2, 0, 0, 0, 0, 0, 0, 0, 0 },  /* torso D10 */
    { 'D', 5, 0, 0, 0, 0, 0, 0, 0, 0 },  /* left shoulder D5 */
    { 'D', 6, 0, 0, 0, 0, 0, 0, 0, 0 },  /* right shoulder D6 */
    { 'D', 3, 0, 0, 0, 0, 0, 0, 0, 0 },  /* right elbow D3 */
    { 'B', 3, 0, 0, 0, 0, 0, 0, 0, 0 },  /* base D11 */
};

/* The status LED on D13 (PB5): level changes and time on. */
static uint8_t led_level;
static uint64_t led_changes;
static avr_cycle_count_t led_on_since, led_on_cycles;

/* Measurements: main-loop iterations (GPIOR0 writes) and the lowest stack pointer. */
static avr_cycle_count_t loop_last_cycle;
static avr_cycle_count_t loop_max_cycles;
static uint64_t loop_count;
static uint64_t loop_over_1ms;
/* SEAGR_SIMAVR_PROFILE=FILE: instructions per program address in the longest loop iteration, written at exit. */
#define FLASH_WORDS 16384
static const char *profile_path;
static uint32_t profile_now[FLASH_WORDS];
static uint32_t profile_longest[FLASH_WORDS];          /* iterations longer than the 1 ms target */
static avr_cycle_count_t loop_max_end_cycle;
static uint16_t sp_min = 0xFFFF;
static uint32_t bss_end;
#define STACK_PAINT 0xA5

/* Paint the RAM between the end of .bss and the top of the stack before the firmware runs. */
static void paint_stack(void)
{
    for (uint32_t a = bss_end; a <= avr->ramend; a++) {
        avr->data[a] = STACK_PAINT;
    }
}

/* Bytes above .bss that still hold the paint: the stack never reached them (cross-checks sp_min). */
static int painted_free_bytes(void)
{
    uint32_t a = bss_end;
    while (a <= avr->ramend && avr->data[a] == STACK_PAINT) {
        a++;
    }
    return (int)(a - bss_end);
}

/* Microseconds of simulated time since t = 0. */
static double sim_us(void)
{
    return started ? (double)(avr->cycle - t0_cycle) * 1e6 / MCU_HZ : 0.0;
}

/* Whole milliseconds of simulated time since t = 0 (for trace lines). */
static long sim_ms(void)
{
    return (long)(sim_us() / 1000.0);
}

/* One line on stdout, flushed at once (the host reads it through a pipe). */
static void out(const char *fmt, ...) __attribute__((format(printf, 1, 2)));
/* printf plus a newline, flushed. */
static void out(const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    vprintf(fmt, ap);
    va_end(ap);
    fputc('\n', stdout);
    fflush(stdout);
}

/* The target's distance now, following a walk in progress. */
static double target_mm(void)
{
    if (walking) {
        avr_cycle_count_t done = avr->cycle - walk_start_cycle;
        if (done >= walk_cycles) {
            walking = false;
            dist_mm = walk_to_mm;
        } else {
            dist_mm = walk_from_mm + (walk_to_mm - walk_from_mm) * (double)done / (double)walk_cycles;
        }
    }
    return dist_mm;
}

/* Print `T <t_ms> dist <mm>` when the target moved 10 mm or more since the last line, and where a walk ends. */
static void trace_distance(void)
{
    bool was_walking = walking;
    double d = target_mm();
    bool walk_ended = was_walking && !walking && d != dist_reported_mm;
    if (opt.trace && (fabs(d - dist_reported_mm) >= 10.0 || walk_ended)) {
        out("T %ld dist %.0f", sim_ms(), d);
        dist_reported_mm = d;
    } else if (!opt.trace) {
        dist_reported_mm = d;
    }
}

/* End of the echo pulse. */
static avr_cycle_count_t echo_fall(avr_t *a, avr_cycle_count_t when, void *param)
{
    (void)a; (void)when; (void)param;
    avr_raise_irq(echo_irq, 0);
    echo_busy = false;
    return 0;
}

/* Start of the echo pulse, its width set by the distance at trigger time. */
static avr_cycle_count_t echo_rise(avr_t *a, avr_cycle_count_t when, void *param)
{
    (void)when; (void)param;
    avr_raise_irq(echo_irq, 1);
    sonar_echoes++;
    avr_cycle_timer_register_usec(a, echo_width_us, echo_fall, NULL);
    return 0;
}

/* Cancel any echo in flight and drive the line to the fault's level. */
static void set_fault(enum fault f)
{
    fault = f;
    avr_cycle_timer_cancel(avr, echo_rise, NULL);
    avr_cycle_timer_cancel(avr, echo_fall, NULL);
    echo_busy = false;
    avr_raise_irq(echo_irq, f == FAULT_STUCK ? 1 : 0);
}

/* Drive D7 as the loop does: low while closed, high while open (the pull-up, also after PORTD writes). */
static void set_estop(bool closed)
{
    estop_closed = closed;
    avr_ioport_external_t ext = { .name = 'D', .mask = 1u << ESTOP_BIT, .value = closed ? 0u : 1u << ESTOP_BIT };
    avr_ioctl(avr, AVR_IOCTL_IOPORT_SET_EXTERNAL('D'), &ext);
    avr_raise_irq(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('D'), ESTOP_BIT), closed ? 0 : 1);
}

/* TRIG on D4: a high pulse of >= 10 us starts a measurement on its falling edge. */
static void trig_changed(avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq; (void)param;
    uint8_t level = value ? 1 : 0;
    if (level == trig_level) {
        return;
    }
    trig_level = level;
    if (level) {
        trig_rise_cycle = avr->cycle;
        return;
    }
    double width_us = (double)(avr->cycle - trig_rise_cycle) * 1e6 / MCU_HZ;
    if (trig_min_us == 0 || width_us < trig_min_us) {
        trig_min_us = width_us;
    }
    if (width_us > trig_max_us) {
        trig_max_us = width_us;
    }
    if (width_us < TRIG_MIN_US || echo_busy || fault != FAULT_NONE) {
        return;
    }
    sonar_pings++;
    double d = target_mm();
    if (d <= 0.0 || d > RANGE_MAX_MM) {
        return;
    }
    echo_width_us = (uint32_t)lround(d * ECHO_US_PER_MM);
    echo_busy = true;
    avr_cycle_timer_register_usec(avr, ECHO_DELAY_US, echo_rise, NULL);
}

/* A servo pin changed: time the pulse from its rising to its falling edge. */
static void servo_changed(avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    struct servo *s = param;
    uint8_t level = value ? 1 : 0;
    if (level == s->level) {
        return;
    }
    s->level = level;
    if (level) {
        s->rise_cycle = avr->cycle;
        return;
    }
    int width_us = (int)lround((double)(avr->cycle - s->rise_cycle) * 1e6 / MCU_HZ);
    s->last_us = width_us;
    s->last_pulse_cycle = avr->cycle;
    s->pulses++;
    if (s->min_us == 0 || width_us < s->min_us) {
        s->min_us = width_us;
    }
    if (width_us > s->max_us) {
        s->max_us = width_us;
    }
    if (width_us != s->reported_us) {
        s->reported_us = width_us;
        if (opt.trace) {
            out("T %ld servo %d %d", sim_ms(), (int)(s - servos), width_us);
        }
    }
}

/* A channel whose pulses stopped is reported as 0 (off). */
static void servo_check_off(void)
{
    for (int ch = 0; ch < SERVO_COUNT; ch++) {
        struct servo *s = &servos[ch];
        if (s->reported_us != 0 && avr->cycle - s->last_pulse_cycle > (avr_cycle_count_t)(SERVO_OFF_US * 16)) {
            s->reported_us = 0;
            if (opt.trace) {
                out("T %ld servo %d 0", sim_ms(), ch);
            }
        }
    }
}

/* D13 changed: count it and add up the time the LED was lit. */
static void led_changed(avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq; (void)param;
    uint8_t level = value ? 1 : 0;
    if (level == led_level) {
        return;
    }
    led_level = level;
    led_changes++;
    if (level) {
        led_on_since = avr->cycle;
    } else {
        led_on_cycles += avr->cycle - led_on_since;
    }
}

/* main.cpp writes GPIOR0 at every loop() entry: the cycles between two writes are one iteration. */
static void gpior0_written(avr_t *a, avr_io_addr_t addr, uint8_t v, void *param)
{
    (void)param;
    a->data[addr] = v;
    if (loop_last_cycle != 0) {
        avr_cycle_count_t d = a->cycle - loop_last_cycle;
        if (d > loop_max_cycles) {
            loop_max_cycles = d;
            loop_max_end_cycle = a->cycle;
            if (profile_path) {
                memcpy(profile_longest, profile_now, sizeof profile_now);
            }
        }
        if (d > (avr_cycle_count_t)(MCU_HZ / 1000.0)) {
            loop_over_1ms++;
        }
    }
    loop_last_cycle = a->cycle;
    loop_count++;
    if (profile_path) {
        memset(profile_now, 0, sizeof profile_now);
    }
}

/* --trace-uart: add a byte to a direction's frame; at its 0x00 print `U <start_us> <end_us> rx|tx <hex>`. */
static void uart_log_byte(struct uart_log *log, const char *dir, uint8_t b, avr_cycle_count_t wire_start)
{
    if (!opt.trace_uart) {
        return;
    }
    if (log->len == 0) {
        log->start_cycle = wire_start;
    }
    if (log->len < UART_LOG_BYTES) {
        log->bytes[log->len] = b;
    }
    log->len++;
    if (b != 0) {
        return;
    }
    char hex[UART_LOG_BYTES * 2 + 1];
    size_t shown = log->len < UART_LOG_BYTES ? log->len : UART_LOG_BYTES;
    for (size_t i = 0; i < shown; i++) {
        snprintf(hex + 2 * i, 3, "%02x", log->bytes[i]);
    }
    double start_us = (double)(log->start_cycle - t0_cycle) * 1e6 / MCU_HZ;
    double end_us = (double)(wire_start + UART_BYTE_CYCLES - t0_cycle) * 1e6 / MCU_HZ;
    out("U %.1f %.1f %s %s%s", start_us, end_us, dir, hex, shown < log->len ? "..." : "");
    log->len = 0;
}

/* A byte the firmware sent: to the pty while a client has it open, else dropped. */
static void uart_out(avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq; (void)param;
    uint8_t b = (uint8_t)value;
    uart_tx_bytes++;
    uart_log_byte(&tx_log, "tx", b, avr->cycle);
    if (!client_open || write(pty_master, &b, 1) != 1) {
        uart_tx_dropped++;
    }
}

/* simavr's receive FIFO has room again. */
static void uart_xon_cb(avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq; (void)value; (void)param;
    uart_xon = true;
}

/* simavr's receive FIFO is full. */
static void uart_xoff_cb(avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq; (void)value; (void)param;
    uart_xon = false;
}

/* Stop simavr's UART from sleeping on every status poll and from echoing to the console. */
static void uart_clear_flags(void)
{
    uint32_t flags = 0;
    avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
    flags &= ~(uint32_t)(AVR_UART_FLAG_POLL_SLEEP | AVR_UART_FLAG_STDIO);
    avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
}

/* The firmware never sleeps, but if it does, simulated time must not wait for the wall clock. */
static void no_sleep(avr_t *a, avr_cycle_count_t how_long)
{
    (void)a; (void)how_long;
}

/* Write the longest iteration's profile: `<byte address hex> <instructions>` per executed address. */
static void write_profile(void)
{
    FILE *f = profile_path ? fopen(profile_path, "w") : NULL;
    if (!f) {
        return;
    }
    for (uint32_t w = 0; w < FLASH_WORDS; w++) {
        if (profile_longest[w]) {
            fprintf(f, "%05x %u\n", w * 2u, profile_longest[w]);
        }
    }
    fclose(f);
}

/* Print every measurement as `M <name> <value>`. */
static void print_stats(void)
{
    out("M sim_ms %ld", sim_ms());
    out("M loop_count %llu", (unsigned long long)loop_count);
    out("M loop_max_cycles %llu", (unsigned long long)loop_max_cycles);
    out("M loop_max_us %.2f", (double)loop_max_cycles * 1e6 / MCU_HZ);
    out("M loop_max_at_ms %.3f", started ? (double)(loop_max_end_cycle - t0_cycle) * 1e3 / MCU_HZ : 0.0);
    out("M loop_over_1ms %llu", (unsigned long long)loop_over_1ms);
    out("M stack_min_sp 0x%04X", sp_min);
    out("M static_ram_end 0x%04X", bss_end);
    out("M free_stack_bytes %d", sp_min == 0xFFFF ? -1 : (int)sp_min - (int)bss_end);
    out("M free_stack_painted_bytes %d", painted_free_bytes());
    out("M sonar_pings %llu", (unsigned long long)sonar_pings);
    out("M sonar_echoes %llu", (unsigned long long)sonar_echoes);
    out("M trig_min_us %.1f", trig_min_us);
    out("M trig_max_us %.1f", trig_max_us);
    out("M uart_rx_bytes %llu", (unsigned long long)uart_rx_bytes);
    out("M uart_tx_bytes %llu", (unsigned long long)uart_tx_bytes);
    out("M uart_tx_dropped %llu", (unsigned long long)uart_tx_dropped);
    out("M resets %u", resets);
    out("M estop_closed %d", estop_closed ? 1 : 0);
    out("M estop_pin %d", (avr->data[PIND_ADDR] >> ESTOP_BIT) & 1);
    out("M led_changes %llu", (unsigned long long)led_changes);
    out("M led_on_ms %.1f", (double)(led_on_cycles + (led_level ? avr->cycle - led_on_since : 0)) * 1e3 / MCU_HZ);
    for (int ch = 0; ch < SERVO_COUNT; ch++) {
        out("M servo%d_pulses %u", ch, servos[ch].pulses);
        out("M servo%d_min_us %d", ch, servos[ch].min_us);
        out("M servo%d_max_us %d", ch, servos[ch].max_us);
    }
}

/* Parse a decimal number that must be the whole token. */
static bool parse_num(const char *s, double *v)
{
    char *end;
    if (!s) {
        return false;
    }
    errno = 0;
    *v = strtod(s, &end);
    return errno == 0 && end != s && *end == '\0' && isfinite(*v);
}

/* Apply one control command (from stdin or the scenario); unknown ones get `ERR <reason>`. */
static void run_command(const char *line)
{
    char buf[LINE_BYTES];
    snprintf(buf, sizeof buf, "%s", line);
    char *save = NULL;
    char *cmd = strtok_r(buf, " \t\r\n", &save);
    char *a1 = strtok_r(NULL, " \t\r\n", &save);
    char *a2 = strtok_r(NULL, " \t\r\n", &save);
    char *extra = strtok_r(NULL, " \t\r\n", &save);
    double v1, v2;
    if (!cmd || cmd[0] == '#') {
        return;
    }
    if (strcmp(cmd, "distance") == 0 && parse_num(a1, &v1) && v1 >= 0 && !a2) {
        walking = false;
        dist_mm = v1;
        trace_distance();
    } else if (strcmp(cmd, "walk") == 0 && parse_num(a1, &v1) && v1 >= 0 && parse_num(a2, &v2) && v2 >= 0 && !extra) {
        walk_from_mm = target_mm();
        walk_to_mm = v1;
        walk_start_cycle = avr->cycle;
        walk_cycles = (avr_cycle_count_t)(v2 * MCU_HZ / 1000.0);
        walking = walk_cycles > 0;
        if (!walking) {
            dist_mm = v1;
        }
        trace_distance();
    } else if (strcmp(cmd, "fault") == 0 && a1 && !a2 &&
               (strcmp(a1, "none") == 0 || strcmp(a1, "noecho") == 0 || strcmp(a1, "stuck") == 0)) {
        set_fault(strcmp(a1, "none") == 0 ? FAULT_NONE : strcmp(a1, "noecho") == 0 ? FAULT_NOECHO : FAULT_STUCK);
    } else if (strcmp(cmd, "estop") == 0 && a1 && !a2 && (strcmp(a1, "open") == 0 || strcmp(a1, "closed") == 0)) {
        set_estop(strcmp(a1, "closed") == 0);
    } else if (strcmp(cmd, "quit") == 0 && !a1) {
        quit_requested = true;
    } else if (strcmp(cmd, "stats") == 0 && !a1) {
        print_stats();
    } else {
        out("ERR bad command: %s", line);
    }
}

/* Load `<t_ms> <command>` lines; exits with a message naming the line on a bad one. */
static void load_scenario(const char *path)
{
    FILE *f = fopen(path, "r");
    if (!f) {
        fprintf(stderr, "seagr-simavr: cannot open scenario %s: %s\n", path, strerror(errno));
        exit(2);
    }
    char line[LINE_BYTES];
    int lineno = 0;
    while (fgets(line, sizeof line, f)) {
        lineno++;
        char *p = line + strspn(line, " \t");
        if (*p == '#' || *p == '\n' || *p == '\r' || *p == '\0') {
            continue;
        }
        char *end;
        double t = strtod(p, &end);
        if (end == p || (*end != ' ' && *end != '\t') || t < 0 || event_count >= MAX_EVENTS) {
            fprintf(stderr, "seagr-simavr: %s:%d: expected `<t_ms> <command>`\n", path, lineno);
            exit(2);
        }
        events[event_count].t_ms = t;
        snprintf(events[event_count].cmd, LINE_BYTES, "%s", end + strspn(end, " \t"));
        event_count++;
    }
    fclose(f);
}

/* Read stdin without blocking and run every complete line; EOF quits unless a scenario runs. */
static void pump_stdin(void)
{
    if (!stdin_open) {
        return;
    }
    char buf[512];
    ssize_t n = read(STDIN_FILENO, buf, sizeof buf);
    if (n == 0) {
        stdin_open = false;
        if (!opt.scenario_path) {
            quit_requested = true;
        }
        return;
    }
    for (ssize_t i = 0; i < n; i++) {
        if (buf[i] == '\n') {
            stdin_line[stdin_len] = '\0';
            run_command(stdin_line);
            stdin_len = 0;
        } else if (stdin_len < LINE_BYTES - 1) {
            stdin_line[stdin_len++] = buf[i];
        }
    }
}

/* Reset the AVR as the Uno's DTR line does when a client opens the port. */
static void reset_avr(void)
{
    avr_reset(avr);
    paint_stack();
    uart_clear_flags();
    uart_xon = true;
    rx_head = rx_tail = 0;
    rx_log.len = tx_log.len = 0;
    loop_last_cycle = 0;
    trig_level = 0;
    for (int ch = 0; ch < SERVO_COUNT; ch++) {
        servos[ch].level = 0;
    }
    if (led_level) {
        led_on_cycles += avr->cycle - led_on_since;
        led_level = 0;
    }
    set_fault(fault);
    resets++;
}

/* Power on or reset the board: the scenario starts again at t = 0 with nobody in front and no fault,
 * as the native simulator does. */
static void start_board(void)
{
    if (started) {
        reset_avr();
    }
    started = true;
    running = true;
    t0_cycle = avr->cycle;
    clock_gettime(CLOCK_MONOTONIC, &wall_t0);
    event_next = 0;
    walking = false;
    dist_mm = 0.0;
    dist_reported_mm = 0.0;
    set_fault(FAULT_NONE);
    set_estop(opt.estop_closed);
}

/* Track whether a client holds the pty open: an open (re)starts the board like the Uno's DTR reset,
 * a close holds it until the next open (unless --no-reset-on-open). */
static void pump_pty_state(void)
{
    struct pollfd p = { pty_master, POLLIN, 0 };
    if (poll(&p, 1, 0) < 0) {
        return;
    }
    bool open_now = !(p.revents & POLLHUP);
    if (open_now && !client_open) {
        client_open = true;
        if (opt.reset_on_open) {
            start_board();
        }
    } else if (!open_now && client_open) {
        client_open = false;
        if (opt.reset_on_open) {
            running = false;
        }
    }
}

/* Move host bytes from the pty to simavr's UART while the receiver is on and XON holds. */
static void pump_uart_rx(void)
{
    if (client_open && rx_head - rx_tail < RX_FIFO_BYTES) {
        uint8_t buf[256];
        size_t room = RX_FIFO_BYTES - (rx_head - rx_tail);
        ssize_t n = read(pty_master, buf, room < sizeof buf ? room : sizeof buf);
        for (ssize_t i = 0; i < n; i++) {
            rx_fifo[rx_head++ % RX_FIFO_BYTES] = buf[i];
        }
    }
    avr_irq_t *in = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
    while (rx_tail != rx_head && uart_xon && (avr->data[UCSR0B_ADDR] & (1u << RXEN0_BIT))) {
        uint8_t b = rx_fifo[rx_tail++ % RX_FIFO_BYTES];
        avr_cycle_count_t wire_start = avr->cycle > rx_wire_free_cycle ? avr->cycle : rx_wire_free_cycle;
        rx_wire_free_cycle = wire_start + UART_BYTE_CYCLES;
        uart_log_byte(&rx_log, "rx", b, wire_start);
        avr_raise_irq(in, b);
        uart_rx_bytes++;
    }
}

/* Scenario commands whose time has come. */
static void pump_scenario(void)
{
    double now_ms = sim_us() / 1000.0;
    while (event_next < event_count && events[event_next].t_ms <= now_ms) {
        run_command(events[event_next++].cmd);
    }
}

/* Hold simulated time to wall-clock time scaled by --speed (0 = as fast as possible). */
static void pace(void)
{
    if (opt.speed <= 0.0) {
        return;
    }
    struct timespec now;
    clock_gettime(CLOCK_MONOTONIC, &now);
    double wall_us = (double)(now.tv_sec - wall_t0.tv_sec) * 1e6 + (double)(now.tv_nsec - wall_t0.tv_nsec) / 1e3;
    double ahead_us = sim_us() / opt.speed - wall_us;
    if (ahead_us > 1000.0) {
        struct timespec ts = { 0, (long)(ahead_us * 1000.0) };
        if (ahead_us >= 1e6) {
            ts.tv_sec = (time_t)(ahead_us / 1e6);
            ts.tv_nsec = (long)(fmod(ahead_us, 1e6) * 1000.0);
        }
        nanosleep(&ts, NULL);
    }
}

/* Everything that is not the CPU: host I/O, control input, the scenario, the target's walk. */
static void pump(void)
{
    pump_pty_state();
    pump_stdin();
    pump_uart_rx();
    pump_scenario();
    trace_distance();
    servo_check_off();
    pace();
}

/* SIGTERM / SIGINT: leave the run loop, print the measurements, exit 0. */
static void on_signal(int sig)
{
    (void)sig;
    stop_requested = 1;
}

/* Parse the options of the simulator process contract. */
static void parse_args(int argc, char **argv)
{
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i];
        if (strcmp(a, "--scenario") == 0 && i + 1 < argc) {
            opt.scenario_path = argv[++i];
        } else if (strcmp(a, "--speed") == 0 && i + 1 < argc && parse_num(argv[i + 1], &opt.speed) && opt.speed >= 0) {
            i++;
        } else if (strcmp(a, "--elf") == 0 && i + 1 < argc) {
            opt.elf_path = argv[++i];
        } else if (strcmp(a, "--estop") == 0 && i + 1 < argc &&
                   (strcmp(argv[i + 1], "open") == 0 || strcmp(argv[i + 1], "closed") == 0)) {
            opt.estop_closed = strcmp(argv[++i], "closed") == 0;
        } else if (strcmp(a, "--no-reset-on-open") == 0) {
            opt.reset_on_open = false;
        } else if (strcmp(a, "--trace") == 0) {
            opt.trace = true;
        } else if (strcmp(a, "--trace-uart") == 0) {
            opt.trace_uart = true;
        } else {
            fprintf(stderr, "usage: seagr-simavr [--elf PATH] [--scenario FILE] [--speed X] [--estop open|closed] [--no-reset-on-open] [--trace] [--trace-uart]\n"
                            "bad or incomplete argument: %s\n", a);
            exit(2);
        }
    }
}

/* simavr's own messages go to stderr (warnings and errors only): stdout is the contract's channel. */
static void log_to_stderr(avr_t *a, const int level, const char *fmt, va_list ap)
{
    (void)a;
    if (level <= LOG_WARNING) {
        vfprintf(stderr, fmt, ap);
    }
}

/* Timer1's interrupt vectors whose flag lives in TIFR1 (overflow, compare A and B, capture). */
static avr_int_vector_t *tifr1_vectors[8];
static int tifr1_vector_count;

/* TIFR1 written: clear only the flags written as 1, as the ATmega328P does (simavr 1.6's own handler
 * clears every raised Timer1 flag, which loses a pending compare-A when the firmware clears OCF1B). */
static void tifr1_written(avr_t *a, avr_io_addr_t addr, uint8_t v, void *param)
{
    (void)addr; (void)param;
    for (int i = 0; i < tifr1_vector_count; i++) {
        if (v & (1u << tifr1_vectors[i]->raised.bit)) {
            avr_clear_interrupt(a, tifr1_vectors[i]);
        }
    }
}

/* Replace simavr's TIFR1 write handler by tifr1_written (unless SEAGR_SIMAVR_STOCK_TIFR1 is set, to show the bug). */
static void fix_tifr1(void)
{
    if (getenv("SEAGR_SIMAVR_STOCK_TIFR1")) {
        return;
    }
    for (int i = 0; i < avr->interrupts.vector_count && tifr1_vector_count < 8; i++) {
        avr_int_vector_t *v = avr->interrupts.vector[i];
        if (v && v->raised.reg == TIFR1_ADDR) {
            tifr1_vectors[tifr1_vector_count++] = v;
        }
    }
    avr->io[AVR_DATA_TO_IO(TIFR1_ADDR)].w.c = tifr1_written;
    avr->io[AVR_DATA_TO_IO(TIFR1_ADDR)].w.param = NULL;
}

/* Load the ELF into a fresh ATmega328P and hook up the sonar, servos, UART and probes. */
static void make_avr(void)
{
    elf_firmware_t fw;
    avr_global_logger_set(log_to_stderr);
    memset(&fw, 0, sizeof fw);
    if (access(opt.elf_path, R_OK) != 0 || elf_read_firmware(opt.elf_path, &fw) != 0) {
        fprintf(stderr, "seagr-simavr: cannot read firmware %s (run `make firmware`)\n", opt.elf_path);
        exit(2);
    }
    if (fw.mmcu[0] == '\0') {
        snprintf(fw.mmcu, sizeof fw.mmcu, "atmega328p");
    }
    fw.frequency = (uint32_t)MCU_HZ;
    avr = avr_make_mcu_by_name(fw.mmcu);
    if (!avr) {
        fprintf(stderr, "seagr-simavr: simavr does not know mcu %s\n", fw.mmcu);
        exit(2);
    }
    avr_init(avr);
    avr_load_firmware(avr, &fw);
    avr->frequency = (uint32_t)MCU_HZ;
    avr->sleep = no_sleep;
    avr->log = 0;
    fix_tifr1();
    bss_end = SRAM_START + fw.datasize + fw.bsssize;
    paint_stack();

    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('D'), 4), trig_changed, NULL);
    echo_irq = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('D'), 2);
    for (int ch = 0; ch < SERVO_COUNT; ch++) {
        avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ(servos[ch].port), servos[ch].bit),
                                servo_changed, &servos[ch]);
    }
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('B'), 5), led_changed, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT), uart_out, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XON), uart_xon_cb, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XOFF), uart_xoff_cb, NULL);
    uart_clear_flags();
    avr_register_io_write(avr, GPIOR0_ADDR, gpior0_written, NULL);
    set_estop(opt.estop_closed);
}

/* Create the pty in raw mode and announce it as the first stdout line. */
static void make_pty(void)
{
    int slave;
    struct termios tio;
    if (openpty(&pty_master, &slave, pty_path, NULL, NULL) != 0) {
        fprintf(stderr, "seagr-simavr: openpty: %s\n", strerror(errno));
        exit(2);
    }
    tcgetattr(slave, &tio);
    cfmakeraw(&tio);
    cfsetispeed(&tio, B115200);
    cfsetospeed(&tio, B115200);
    tcsetattr(slave, TCSANOW, &tio);
    close(slave);  /* from now on POLLHUP on the master means: no client has the port open */
    fcntl(pty_master, F_SETFL, fcntl(pty_master, F_GETFL) | O_NONBLOCK);
    out("PTY %s", pty_path);
}

/* Options, the AVR and its parts, the pty; then run until quit, EOF without a scenario, or a signal. */
int main(int argc, char **argv)
{
    parse_args(argc, argv);
    profile_path = getenv("SEAGR_SIMAVR_PROFILE");
    if (opt.scenario_path) {
        load_scenario(opt.scenario_path);
    }
    signal(SIGPIPE, SIG_IGN);
    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_signal;
    sigaction(SIGTERM, &sa, NULL);
    sigaction(SIGINT, &sa, NULL);
    fcntl(STDIN_FILENO, F_SETFL, fcntl(STDIN_FILENO, F_GETFL) | O_NONBLOCK);

    make_avr();
    make_pty();
    if (!opt.reset_on_open) {
        start_board();
    }

    while (!stop_requested && !quit_requested) {
        if (!running) {
            /* Held in reset until a client opens the port. */
            struct pollfd p[2] = { { pty_master, POLLIN, 0 }, { STDIN_FILENO, POLLIN, 0 } };
            poll(p, stdin_open ? 2 : 1, 20);
            pump_pty_state();
            pump_stdin();
            continue;
        }
        if (profile_path && avr->pc / 2u < FLASH_WORDS) {
            profile_now[avr->pc / 2u]++;
        }
        int state = avr_run(avr);
        uint16_t sp = (uint16_t)(avr->data[SPL_ADDR] | (avr->data[SPH_ADDR] << 8));
        if (sp < sp_min) {
            sp_min = sp;
        }
        if (state == cpu_Done || state == cpu_Crashed) {
            out("ERR firmware stopped (%s) at pc 0x%04X", state == cpu_Done ? "done" : "crashed", avr->pc);
            exit_code = 1;
            break;
        }
        if (avr->cycle >= next_pump_cycle) {
            next_pump_cycle = avr->cycle + (avr_cycle_count_t)(PUMP_US * 16);
            pump();
        }
    }
    print_stats();
    write_profile();
    return exit_code;
}
