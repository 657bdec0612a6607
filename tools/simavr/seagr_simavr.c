/* seagr_simavr.c: runs the real SEAGR AVR firmware on simavr with a simulated HC-SR04, servo pulse recorder and a pty for the host; the process contract is sim_contract.c's. */
#define _GNU_SOURCE
#include <stdarg.h>           /* va_list (simavr's logger) */
#include <math.h>             /* lround */
#include <stdbool.h>
#include <stdint.h>
#include <stdio.h>            /* fprintf, fopen */
#include <stdlib.h>           /* getenv, exit */
#include <string.h>           /* strcmp, memcpy */
#include <time.h>             /* clock_gettime, nanosleep */
#include <unistd.h>           /* access, write */

#include <sim_avr.h>         /* avr_t, avr_run, avr_reset */
#include <sim_elf.h>         /* elf_read_firmware */
#include <sim_io.h>          /* avr_io_getirq, avr_register_io_write */
#include <sim_irq.h>         /* avr_raise_irq, avr_irq_register_notify */
#include <sim_cycle_timers.h> /* avr_cycle_timer_register_usec */
#include <avr_ioport.h>      /* AVR_IOCTL_IOPORT_GETIRQ */
#include <avr_uart.h>        /* AVR_IOCTL_UART_GETIRQ, UART_IRQ_*, flags */
#include <avr_eeprom.h>      /* AVR_IOCTL_EEPROM_GET: the cells the EEPROM model writes */

#include "sim_contract.h"    /* options, commands, scenario, pty, trace, stats: shared with seagr-fwsim */
#include "sim_model.h"       /* the target and the HC-SR04 echo timing: shared with seagr-fwsim */
#include "seagr_protocol.h"  /* SEAGR_PIN_*, SEAGR_SERVO_PORT*_BITS: the pin map of protocol/seagr.toml */

#define MCU_HZ 16000000.0
#define SERVO_COUNT ((int)SEAGR_SERVO_COUNT)
#define SERVO_OFF_US 45000      /* no pulse for this long: the channel is off */
#define PUMP_US 200             /* host I/O, scenario and pacing every 200 us of simulated time */
#define RX_FIFO_BYTES 4096
#define GPIOR0_ADDR 0x3E        /* data-space address of GPIOR0: main.cpp writes it on every loop() */
#define UCSR0B_ADDR 0xC1
#define RXEN0_BIT 4
#define SPL_ADDR 0x5D
#define SPH_ADDR 0x5E
#define SRAM_START 0x100
#define PINB_ADDR 0x23
#define PIND_ADDR 0x29
#define TIFR1_ADDR 0x36         /* data-space address of TIFR1: write 1 to clear a flag */
#define EECR_ADDR 0x3F          /* data-space addresses of the EEPROM's control, data and address registers */
#define EEDR_ADDR 0x40
#define EEARL_ADDR 0x41
#define EEARH_ADDR 0x42
#define EECR_EERE 0x01u
#define EECR_EEPE 0x02u
#define EECR_EEMPE 0x04u
#define EECR_EERIE 0x08u
#define EECR_EEPM 0x30u         /* the programming mode bits: */
#define EEPM_ERASE_WRITE 0x00u  /* erase and write, 3.4 ms */
#define EEPM_ERASE_ONLY 0x10u   /* 1.8 ms */
#define EEPM_WRITE_ONLY 0x20u   /* 1.8 ms: can only clear bits */
#define EEPROM_BYTES 1024u
/* A pin of the map as simavr names it: its port letter and bit. */
#define PIN_PORT(on_portb) ((on_portb) ? 'B' : 'D')
#define ESTOP_PORT PIN_PORT(SEAGR_PIN_ESTOP_ON_PORTB)  /* the e-stop loop, a normally-closed button to GND */
#define ESTOP_BIT SEAGR_PIN_ESTOP_BIT
#define UART_BYTE_CYCLES 1360   /* 10 bits at 117647 Bd (UBRR 16 with U2X, as the firmware sets it) */
#define UART_LOG_BYTES 128      /* --trace-uart prints at most this many bytes of a frame */

#define NAME "seagr-simavr"

/* The contract's options, and this harness's own. */
struct options {
    sim_options_t sim;
    const char *elf_path;
    bool trace_uart;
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

static struct options opt;
static avr_t *avr;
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
static uint8_t rx_fifo[RX_FIFO_BYTES];
static size_t rx_head, rx_tail;
static bool uart_xon = true;
static uint64_t uart_rx_bytes, uart_tx_bytes, uart_tx_dropped;

/* --trace-uart: one frame in each direction being collected up to its 0x00, with its wire times. */
struct uart_log {
    uint8_t bytes[UART_LOG_BYTES];
    size_t len;
    avr_cycle_count_t start_cycle;
};
static struct uart_log rx_log, tx_log;
static avr_cycle_count_t rx_wire_free_cycle;

/* The HC-SR04 model (sim_model.h) on the pin map's TRIG and ECHO pins. */
static sim_target_t target;
static int fault = SIM_FAULT_NONE;
static uint8_t trig_level;
static avr_cycle_count_t trig_rise_cycle;
static bool echo_busy;
static uint32_t echo_width_us;
static avr_irq_t *echo_irq;
static uint64_t sonar_pings, sonar_echoes;
static double trig_min_us, trig_max_us;  /* TRIG pulse widths seen */

/* The e-stop loop: closed = the button holds the pin at GND, open = the pull-up reads high. */
static bool estop_closed = true;

/* The EEPROM model (model_eeprom): simavr's cells, the byte being programmed and counts. */
static uint8_t *eeprom_cells;
static uint16_t eeprom_addr;     /* the byte being programmed */
static uint8_t eeprom_value;     /* what it holds at the end */
static uint64_t eeprom_writes, eeprom_cut;  /* bytes programmed; programming cut short by a reset */

/* Servo recorder, in the order of enum seagr_servo; each channel's port and bit from the pin map (servo_pins). */
static struct servo servos[SERVO_COUNT];
static const uint8_t servo_portb_bits[SERVO_COUNT] = SEAGR_SERVO_PORTB_BITS;
static const uint8_t servo_portd_bits[SERVO_COUNT] = SEAGR_SERVO_PORTD_BITS;
_Static_assert(SEAGR_SERVO_COUNT == SIM_SERVOS, "the pin map's servo count differs from the contract's stats arrays");

/* Each servo channel's port and bit, read from the pin map's per-channel port masks. */
static void servo_pins(void)
{
    for (int ch = 0; ch < SERVO_COUNT; ch++) {
        unsigned mask = servo_portb_bits[ch] ? servo_portb_bits[ch] : servo_portd_bits[ch];
        if (mask == 0 || (mask & (mask - 1u)) != 0 || (servo_portb_bits[ch] && servo_portd_bits[ch])) {
            fprintf(stderr, NAME ": servo channel %d is not on one pin of port B or D in seagr_protocol.h\n", ch);
            exit(2);
        }
        servos[ch].port = PIN_PORT(servo_portb_bits[ch] != 0);
        servos[ch].bit = (uint8_t)__builtin_ctz(mask);
    }
}

/* The status LED: level changes and time on. */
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


/* Simulated time of the board's runs before its latest (re)start: the world's clock goes on across resets. */
static double world_base_us;

/* Whole microseconds of the world's clock (the target's walk follows it; it stands still while the board is held). */
static uint64_t sim_now_us(void)
{
    return (uint64_t)(world_base_us + sim_us());
}

/* The target's distance now, following a walk in progress. */
static double target_mm(void)
{
    return sim_target_at(&target, sim_now_us());
}

/* The target's trace line (the contract's rule: a 10 mm move, or where a walk ends). */
static void trace_target(void)
{
    double d = target_mm();
    sim_trace_target(sim_us() / 1000.0, d, target.walking);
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
static void set_fault(int f)
{
    fault = f;
    avr_cycle_timer_cancel(avr, echo_rise, NULL);
    avr_cycle_timer_cancel(avr, echo_fall, NULL);
    echo_busy = false;
    avr_raise_irq(echo_irq, f == SIM_FAULT_STUCK ? 1 : 0);
}

/* Drive the e-stop pin as the loop does: low while closed, high while open (the pull-up, also after port writes). */
static void set_estop(bool closed)
{
    estop_closed = closed;
    avr_ioport_external_t ext = { .name = ESTOP_PORT, .mask = 1u << ESTOP_BIT, .value = closed ? 0u : 1u << ESTOP_BIT };
    avr_ioctl(avr, AVR_IOCTL_IOPORT_SET_EXTERNAL(ESTOP_PORT), &ext);
    avr_raise_irq(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ(ESTOP_PORT), ESTOP_BIT), closed ? 0 : 1);
}

/* TRIG: a high pulse of >= 10 us starts a measurement on its falling edge. */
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
    if (width_us < SIM_TRIG_MIN_US || echo_busy || fault != SIM_FAULT_NONE) {
        return;
    }
    sonar_pings++;
    echo_width_us = sim_echo_width_us(target_mm());
    echo_busy = true;
    avr_cycle_timer_register_usec(avr, SIM_ECHO_DELAY_US, echo_rise, NULL);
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
        sim_trace_servo(sim_us() / 1000.0, (unsigned)(s - servos), (unsigned)width_us);
    }
}

/* A channel whose pulses stopped is reported as 0 (off). */
static void servo_check_off(void)
{
    for (int ch = 0; ch < SERVO_COUNT; ch++) {
        struct servo *s = &servos[ch];
        if (s->reported_us != 0 && avr->cycle - s->last_pulse_cycle > (avr_cycle_count_t)(SERVO_OFF_US * 16)) {
            s->reported_us = 0;
            sim_trace_servo(sim_us() / 1000.0, (unsigned)ch, 0u);
        }
    }
}

/* The LED pin changed: count it and add up the time the LED was lit. */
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
    sim_out("U %.1f %.1f %s %s%s", start_us, end_us, dir, hex, shown < log->len ? "..." : "");
    log->len = 0;
}

/* A byte the firmware sent: to the pty while a client has it open, else dropped. */
static void uart_out(avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq; (void)param;
    uint8_t b = (uint8_t)value;
    uart_tx_bytes++;
    uart_log_byte(&tx_log, "tx", b, avr->cycle);
    if (!sim_pty_client() || write(pty_master, &b, 1) != 1) {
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

/* The contract's common figures. */
static void fill_stats(sim_stats_t *st)
{
    st->sim_ms = sim_us() / 1000.0;
    st->sonar_pings = sonar_pings;
    st->sonar_echoes = sonar_echoes;
    st->uart_rx_bytes = uart_rx_bytes;
    st->uart_tx_bytes = uart_tx_bytes;
    for (int ch = 0; ch < SERVO_COUNT; ch++) {
        st->servo_pulses[ch] = servos[ch].pulses;
        st->servo_min_us[ch] = servos[ch].min_us;
        st->servo_max_us[ch] = servos[ch].max_us;
    }
}

/* This harness's own measurements as `M <name> <value>` lines. */
static void print_extra_stats(void)
{
    sim_stat("loop_count", "%llu", (unsigned long long)loop_count);
    sim_stat("loop_max_cycles", "%llu", (unsigned long long)loop_max_cycles);
    sim_stat("loop_max_us", "%.2f", (double)loop_max_cycles * 1e6 / MCU_HZ);
    sim_stat("loop_max_at_ms", "%.3f", started ? (double)(loop_max_end_cycle - t0_cycle) * 1e3 / MCU_HZ : 0.0);
    sim_stat("loop_over_1ms", "%llu", (unsigned long long)loop_over_1ms);
    sim_stat("stack_min_sp", "0x%04X", sp_min);
    sim_stat("static_ram_end", "0x%04X", bss_end);
    sim_stat("free_stack_bytes", "%d", sp_min == 0xFFFF ? -1 : (int)sp_min - (int)bss_end);
    sim_stat("free_stack_painted_bytes", "%d", painted_free_bytes());
    sim_stat("trig_min_us", "%.1f", trig_min_us);
    sim_stat("trig_max_us", "%.1f", trig_max_us);
    sim_stat("eeprom_writes", "%llu", (unsigned long long)eeprom_writes);
    sim_stat("eeprom_writes_cut", "%llu", (unsigned long long)eeprom_cut);
    sim_stat("uart_tx_dropped", "%llu", (unsigned long long)uart_tx_dropped);
    sim_stat("estop_pin", "%d", (avr->data[SEAGR_PIN_ESTOP_ON_PORTB ? PINB_ADDR : PIND_ADDR] >> ESTOP_BIT) & 1);
    sim_stat("led_changes", "%llu", (unsigned long long)led_changes);
    sim_stat("led_on_ms", "%.1f",
             (double)(led_on_cycles + (led_level ? avr->cycle - led_on_since : 0)) * 1e3 / MCU_HZ);
}

/* The contract's world commands on the simulated parts. */
static void apply(const sim_command_t *c)
{
    switch (c->kind) {
    case SIM_CMD_DISTANCE:
        sim_target_set(&target, c->mm);
        break;
    case SIM_CMD_WALK:
        sim_target_walk(&target, c->mm, (uint64_t)c->duration_ms * 1000u, sim_now_us());
        break;
    case SIM_CMD_FAULT:
        set_fault(c->fault);
        break;
    case SIM_CMD_ESTOP:
        set_estop(c->estop_closed != 0);
        break;
    default:
        break;
    }
}

/* Reset the AVR as the Uno's DTR line does when a client opens the port. */
static void reset_avr(void)
{
    if (avr->data[EECR_ADDR] & EECR_EEPE) {
        eeprom_cut++;  /* the cell stays erased: avr_reset drops the timer that would have written it */
    }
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
    set_estop(estop_closed);
}

/* Power on or reset the board (t = 0): the world stays as it is (target, walk, fault, e-stop loop) and the
 * contract applies what was typed while the board was held. */
static void start_board(void)
{
    if (started) {
        world_base_us += sim_us();
        reset_avr();
    }
    started = true;
    running = true;
    t0_cycle = avr->cycle;
    clock_gettime(CLOCK_MONOTONIC, &wall_t0);
    sim_board_started();
}

/* Look at the port: an open (re)starts the board like the Uno's DTR reset, a close holds it until the
 * next open (unless --no-reset-on-open). */
static void pump_pty_state(void)
{
    enum sim_board_action act = sim_pty_update();
    if (act == SIM_BOARD_START) {
        start_board();
    } else if (act == SIM_BOARD_HOLD) {
        running = false;
    }
}

/* Move host bytes from the pty to simavr's UART while the receiver is on and XON holds. */
static void pump_uart_rx(void)
{
    if (sim_pty_client() && rx_head - rx_tail < RX_FIFO_BYTES) {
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


/* Hold simulated time to wall-clock time scaled by --speed (0 = as fast as possible). */
static void pace(void)
{
    if (opt.sim.speed <= 0.0) {
        return;
    }
    struct timespec now;
    clock_gettime(CLOCK_MONOTONIC, &now);
    double wall_us = (double)(now.tv_sec - wall_t0.tv_sec) * 1e6 + (double)(now.tv_nsec - wall_t0.tv_nsec) / 1e3;
    double ahead_us = sim_us() / opt.sim.speed - wall_us;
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
    sim_control_pump(running);
    pump_uart_rx();
    sim_scenario_run_due(sim_us() / 1000.0);
    trace_target();
    servo_check_off();
    pace();
}

/* Parse the contract's options and this harness's own (--elf, --trace-uart). */
static void parse_args(int argc, char **argv)
{
    sim_options_init(&opt.sim);
    opt.elf_path = "build/avr/seagr.elf";
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i];
        if (sim_options_take(&opt.sim, NAME, argc, argv, &i)) {
            continue;
        }
        if (strcmp(a, "--elf") == 0 && i + 1 < argc) {
            opt.elf_path = argv[++i];
        } else if (strcmp(a, "--trace-uart") == 0) {
            opt.trace_uart = true;
        } else {
            fprintf(stderr, "usage: " NAME " [--elf PATH] " SIM_OPTIONS_USAGE " [--trace-uart]\n"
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

/* The EEPROM as the ATmega328P programs it (simavr 1.6 writes a byte at once and clears EEPE at once): EEPE
 * stays set while a byte is programmed, 3.4 ms for erase and write (1.8 ms for erase or write only); the cell
 * is erased when programming starts and holds the new value only at the end, so a reset in between leaves it
 * erased (0xFF); a read or another write while EEPE is set is ignored, as the datasheet says. */

static avr_cycle_count_t eempe_expired(avr_t *a, avr_cycle_count_t when, void *param)
{
    (void)when; (void)param;
    a->data[EECR_ADDR] &= (uint8_t)~EECR_EEMPE;  /* EEPE must follow EEMPE within four cycles */
    return 0;
}

static avr_cycle_count_t eeprom_programmed(avr_t *a, avr_cycle_count_t when, void *param)
{
    (void)when; (void)param;
    eeprom_cells[eeprom_addr] = eeprom_value;
    a->data[EECR_ADDR] &= (uint8_t)~EECR_EEPE;
    eeprom_writes++;
    return 0;
}

/* EECR written: arm (EEMPE), program (EEPE within four cycles of EEMPE, while not busy), read (EERE). */
static void eecr_written(avr_t *a, avr_io_addr_t addr, uint8_t v, void *param)
{
    (void)addr; (void)param;
    uint8_t was = a->data[EECR_ADDR];
    bool busy = (was & EECR_EEPE) != 0;
    uint16_t cell = (uint16_t)((a->data[EEARL_ADDR] | (a->data[EEARH_ADDR] << 8)) & (EEPROM_BYTES - 1u));
    if (v & EECR_EERIE) {
        fprintf(stderr, NAME ": the firmware enabled the EEPROM-ready interrupt, which this model does not raise\n");
        exit(2);
    }
    uint8_t now = (uint8_t)((v & (EECR_EEPM | EECR_EEMPE)) | (was & (EECR_EEPE | EECR_EEMPE)));
    if (busy) {
        now = (uint8_t)((now & ~EECR_EEPM) | (was & EECR_EEPM));  /* the mode cannot change while programming */
    }
    if ((v & EECR_EEMPE) && !(was & EECR_EEMPE)) {
        avr_cycle_timer_register(a, 4, eempe_expired, NULL);
    }
    if ((v & EECR_EEPE) && (was & EECR_EEMPE) && !busy) {
        uint8_t mode = now & EECR_EEPM;
        uint8_t data = a->data[EEDR_ADDR];
        eeprom_addr = cell;
        if (mode == EEPM_WRITE_ONLY) {
            eeprom_value = (uint8_t)(eeprom_cells[cell] & data);
        } else {
            eeprom_value = mode == EEPM_ERASE_ONLY ? 0xFFu : data;
            eeprom_cells[cell] = 0xFFu;  /* erased first */
        }
        now = (uint8_t)((now | EECR_EEPE) & ~EECR_EEMPE);
        avr_cycle_timer_register_usec(a, mode == EEPM_ERASE_WRITE ? 3400u : 1800u, eeprom_programmed, NULL);
    } else if ((v & EECR_EERE) && !busy) {
        a->data[EEDR_ADDR] = eeprom_cells[cell];
    }
    a->data[EECR_ADDR] = now;
}

/* Replace simavr's EECR write handler by the model above (unless SEAGR_SIMAVR_STOCK_EEPROM is set). */
static void model_eeprom(void)
{
    if (getenv("SEAGR_SIMAVR_STOCK_EEPROM")) {
        return;
    }
    avr_eeprom_desc_t desc = { .ee = NULL, .offset = 0, .size = 0 };
    avr_ioctl(avr, AVR_IOCTL_EEPROM_GET, &desc);  /* simavr 1.6 answers -1 but points desc.ee at the cells */
    if (desc.ee == NULL) {
        fprintf(stderr, NAME ": simavr gave no EEPROM for this mcu\n");
        exit(2);
    }
    eeprom_cells = desc.ee;
    avr->io[AVR_DATA_TO_IO(EECR_ADDR)].w.c = eecr_written;
    avr->io[AVR_DATA_TO_IO(EECR_ADDR)].w.param = NULL;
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
    model_eeprom();
    bss_end = SRAM_START + fw.datasize + fw.bsssize;
    paint_stack();

    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ(PIN_PORT(SEAGR_PIN_SONAR_TRIG_ON_PORTB)),
                                          SEAGR_PIN_SONAR_TRIG_BIT), trig_changed, NULL);
    echo_irq = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ(PIN_PORT(SEAGR_PIN_SONAR_ECHO_ON_PORTB)), SEAGR_PIN_SONAR_ECHO_BIT);
    servo_pins();
    for (int ch = 0; ch < SERVO_COUNT; ch++) {
        avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ(servos[ch].port), servos[ch].bit),
                                servo_changed, &servos[ch]);
    }
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ(PIN_PORT(SEAGR_PIN_LED_ON_PORTB)), SEAGR_PIN_LED_BIT),
                            led_changed, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT), uart_out, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XON), uart_xon_cb, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XOFF), uart_xoff_cb, NULL);
    uart_clear_flags();
    avr_register_io_write(avr, GPIOR0_ADDR, gpior0_written, NULL);
    set_estop(opt.sim.estop_closed != 0);
}

/* Options, the AVR and its parts, the pty; then run until quit, EOF without a scenario, or a signal. */
int main(int argc, char **argv)
{
    parse_args(argc, argv);
    profile_path = getenv("SEAGR_SIMAVR_PROFILE");
    static const sim_program_t program = { NAME, apply, fill_stats, print_extra_stats, trace_target };
    sim_contract_init(&program, &opt.sim);
    make_avr();
    pty_master = sim_pty_open();
    pump_pty_state();

    while (!sim_contract_done()) {
        if (!running) {
            /* Held in reset until a client opens the port: the contract waits on stdin alone (the master
             * would report POLLHUP at once), SIM_HELD_POLL_MS at a time, so a held board costs almost no CPU. */
            sim_wait_held();
            pump_pty_state();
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
            sim_out("ERR firmware stopped (%s) at pc 0x%04X", state == cpu_Done ? "done" : "crashed", avr->pc);
            exit_code = 1;
            break;
        }
        if (avr->cycle >= next_pump_cycle) {
            next_pump_cycle = avr->cycle + (avr_cycle_count_t)(PUMP_US * 16);
            pump();
        }
    }
    sim_print_stats();
    write_profile();
    return exit_code;
}
