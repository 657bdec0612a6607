/* sim_hal.c: the simulated board: seagr_hal.h on a virtual clock (HC-SR04, 20 ms servo periods, UART at 115200, EEPROM timing). */
#include <string.h>      /* memset, memcpy */
#include "seagr_core.h"  /* seagr_core_init, seagr_core_tick, seagr_core_gate_hook */
#include "seagr_hal.h"   /* the interface implemented here */
#include "seagr_protocol.h"
#include "sim_api.h"
#include "sim_model.h"   /* the target and the echo timing, shared with seagr-simavr */

#define LOG_CAP 65536u                 /* servo changes and transitions kept until read */
#define WIRE_CAP (1u << 20)            /* bytes on the wire kept until read */
#define HOST_CAP (1u << 16)            /* host bytes not yet delivered */
#define SERVO_PERIOD_US SEAGR_SERVO_PERIOD_US
#define MIN_TRIGGER_GAP_US 30000u

/* A byte ring of fixed capacity. */
typedef struct ring {
    uint8_t *buf;
    size_t cap, head, len;
} ring_t;

static uint8_t wire_buf[WIRE_CAP], host_buf[HOST_CAP], tx_buf[SIM_UART_TX_FIFO], rx_buf[SIM_UART_RX_FIFO];
static sim_servo_event_t servo_log[LOG_CAP];
static sim_transition_t gate_log[LOG_CAP];

static struct sim {
    uint64_t now_us;
    uint32_t offset_us;
    uint32_t tick_us;
    sim_target_t target;
    int fault;
    /* sonar */
    int echo_pending;            /* a rise and fall are scheduled */
    uint64_t rise_at_us, fall_at_us;
    uint8_t echo_bits;
    uint32_t rise_stamp, fall_stamp;
    uint32_t triggers, echoes;
    uint64_t last_trigger_us, min_gap_us;
    /* servos */
    uint16_t pending_us[SEAGR_SERVO_COUNT], output_us[SEAGR_SERVO_COUNT];
    uint64_t next_period_us;
    uint64_t servo_writes;
    size_t servo_head, servo_len, gate_head, gate_len;
    /* uart */
    ring_t wire, host, tx, rx;
    uint64_t tx_next_ns, rx_next_ns;
    /* eeprom */
    uint8_t eeprom[SIM_EEPROM_BYTES];
    uint64_t eeprom_busy_until_us;
    int eeprom_fail;
    uint32_t eeprom_addr;        /* the byte being written until eeprom_busy_until_us */
    uint64_t eeprom_writes;
    int led;
    uint32_t problems[6];
} S;

/* The e-stop loop (outside the board: power-on and reset keep it); closed until sim_set_estop_closed says otherwise. */
static int estop_closed = 1;

/* Append a byte; false when full. */
static int ring_put(ring_t *r, uint8_t b)
{
    if (r->len == r->cap) {
        return 0;
    }
    r->buf[(r->head + r->len) % r->cap] = b;
    r->len++;
    return 1;
}

/* Remove the oldest byte; -1 when empty. */
static int ring_get(ring_t *r)
{
    if (r->len == 0) {
        return -1;
    }
    uint8_t b = r->buf[r->head];
    r->head = (r->head + 1) % r->cap;
    r->len--;
    return b;
}

/* The core's clock for a simulated time. */
static uint32_t core_clock(uint64_t t_us)
{
    return (uint32_t)(t_us + S.offset_us);
}

/* Record a gate transition (the core's hook). */
static void on_gate(uint8_t from, uint8_t to, uint32_t now_us)
{
    (void)now_us;
    if (S.gate_len == LOG_CAP) {
        S.problems[5]++;
        return;
    }
    gate_log[(S.gate_head + S.gate_len) % LOG_CAP] = (sim_transition_t){S.now_us, from, to};
    S.gate_len++;
}

/* Empty the UART and servo state of a (re)starting board and start the core. */
static void boot(void)
{
    S.wire = (ring_t){wire_buf, WIRE_CAP, 0, 0};
    S.host = (ring_t){host_buf, HOST_CAP, 0, 0};
    S.tx = (ring_t){tx_buf, SIM_UART_TX_FIFO, 0, 0};
    S.rx = (ring_t){rx_buf, SIM_UART_RX_FIFO, 0, 0};
    S.tx_next_ns = S.rx_next_ns = S.now_us * 1000u;
    memset(S.pending_us, 0, sizeof S.pending_us);
    S.echo_pending = 0;
    S.echo_bits = 0;
    S.next_period_us = S.now_us;
    seagr_core_extra_capabilities = SEAGR_CAPABILITY_SIMULATOR;
    seagr_core_gate_hook = on_gate;
    seagr_core_init(core_clock(S.now_us));
}

/* Power on: blank EEPROM, time 0, the core started. */
void sim_power_on(uint32_t clock_offset_us, uint32_t tick_us)
{
    memset(&S, 0, sizeof S);
    memset(S.eeprom, 0xFF, sizeof S.eeprom);
    S.offset_us = clock_offset_us;
    S.tick_us = tick_us ? tick_us : 100u;
    boot();
}

/* Reset the board: EEPROM and clock kept, UART emptied, core restarted. A byte whose write is still
 * in progress is left erased (0xFF): the ATmega328P erases, then writes, and a reset ends both. */
void sim_reset(void)
{
    if (!hal_eeprom_ready()) {
        S.eeprom[S.eeprom_addr] = 0xFFu;
        S.eeprom_busy_until_us = S.now_us;
    }
    boot();
}

/* EEPROM byte writes started since power on. */
uint64_t sim_eeprom_writes(void)
{
    return S.eeprom_writes;
}

/* Simulated time since power on. */
uint64_t sim_now_us(void)
{
    return S.now_us;
}

/* Put the sonar target at mm from now on. */
void sim_set_distance_mm(double mm)
{
    sim_target_set(&S.target, mm);
}

/* Move the target linearly to mm over duration_ms. */
void sim_walk_mm(double mm, uint32_t duration_ms)
{
    sim_target_walk(&S.target, mm, (uint64_t)duration_ms * 1000u, S.now_us);
}

/* The target's distance now. */
double sim_distance_mm(void)
{
    return sim_target_at(&S.target, S.now_us);
}

/* Set the sonar fault (none, no echo, stuck high). */
void sim_set_fault(int kind)
{
    S.fault = kind;
    if (kind == SIM_FAULT_STUCK) {
        S.echo_pending = 0;
    }
}

/* Close (1) or open (0) the e-stop loop on D7. */
void sim_set_estop_closed(int closed)
{
    estop_closed = closed ? 1 : 0;
}

/* Deliver due edges, servo periods, UART bytes; then one core tick. */
static void step(void)
{
    S.now_us += S.tick_us;
    if (S.echo_pending && S.now_us >= S.rise_at_us && !(S.echo_bits & SEAGR_ECHO_ROSE)) {
        S.echo_bits |= SEAGR_ECHO_ROSE;
        S.rise_stamp = core_clock(S.rise_at_us);
        S.echoes++;
    }
    if (S.echo_pending && S.now_us >= S.fall_at_us) {
        S.echo_bits |= SEAGR_ECHO_FELL;
        S.fall_stamp = core_clock(S.fall_at_us);
        S.echo_pending = 0;
    }
    while (S.now_us >= S.next_period_us) {
        for (uint32_t ch = 0; ch < SEAGR_SERVO_COUNT; ch++) {
            if (S.output_us[ch] != S.pending_us[ch]) {
                S.output_us[ch] = S.pending_us[ch];
                if (S.servo_len == LOG_CAP) {
                    S.problems[5]++;
                } else {
                    servo_log[(S.servo_head + S.servo_len) % LOG_CAP] =
                        (sim_servo_event_t){S.next_period_us, ch, S.output_us[ch]};
                    S.servo_len++;
                }
            }
        }
        S.next_period_us += SERVO_PERIOD_US;
    }
    uint64_t now_ns = S.now_us * 1000u;
    while (S.tx_next_ns <= now_ns) {
        int b = ring_get(&S.tx);
        if (b < 0) {
            S.tx_next_ns = now_ns;
            break;
        }
        ring_put(&S.wire, (uint8_t)b);
        S.tx_next_ns += SIM_UART_BYTE_NS;
    }
    while (S.rx_next_ns <= now_ns) {
        int b = ring_get(&S.host);
        if (b < 0) {
            S.rx_next_ns = now_ns;
            break;
        }
        if (!ring_put(&S.rx, (uint8_t)b)) {
            S.problems[3]++;
        }
        S.rx_next_ns += SIM_UART_BYTE_NS;
    }
    seagr_core_tick(core_clock(S.now_us));
}

/* Run whole ticks for us microseconds. */
void sim_advance_us(uint64_t us)
{
    uint64_t end = S.now_us + us;
    while (S.now_us + S.tick_us <= end) {
        step();
    }
}

/* Queue host bytes for the wire. */
size_t sim_feed(const uint8_t *data, size_t n)
{
    size_t i = 0;
    while (i < n && ring_put(&S.host, data[i])) {
        i++;
    }
    return i;
}

/* Take bytes the board has put on the wire. */
size_t sim_read(uint8_t *out, size_t max)
{
    size_t n = 0;
    int b;
    while (n < max && (b = ring_get(&S.wire)) >= 0) {
        out[n++] = (uint8_t)b;
    }
    return n;
}

/* A servo's pulse in effect now. */
uint32_t sim_servo_us(uint32_t channel)
{
    return channel < SEAGR_SERVO_COUNT ? S.output_us[channel] : 0u;
}

/* Pop servo pulse changes, oldest first. */
size_t sim_servo_log(sim_servo_event_t *out, size_t max)
{
    size_t n = 0;
    while (n < max && S.servo_len) {
        out[n++] = servo_log[S.servo_head];
        S.servo_head = (S.servo_head + 1) % LOG_CAP;
        S.servo_len--;
    }
    return n;
}

/* Pop gate transitions, oldest first. */
size_t sim_transitions(sim_transition_t *out, size_t max)
{
    size_t n = 0;
    while (n < max && S.gate_len) {
        out[n++] = gate_log[S.gate_head];
        S.gate_head = (S.gate_head + 1) % LOG_CAP;
        S.gate_len--;
    }
    return n;
}

/* One of the HAL's problem counters (see sim_api.h). */
uint32_t sim_problem(uint32_t which)
{
    if (which == 4u) {
        return seagr_core_refused_transitions();
    }
    return which < 6u ? S.problems[which] : 0u;
}

/* Trigger pulses sent so far. */
uint32_t sim_triggers(void)
{
    return S.triggers;
}

/* Echoes returned so far. */
uint32_t sim_echoes(void)
{
    return S.echoes;
}

/* Shortest spacing seen between two trigger pulses. */
uint64_t sim_min_trigger_gap_us(void)
{
    return S.min_gap_us;
}

/* Read an EEPROM byte. */
uint32_t sim_eeprom_read(uint32_t addr)
{
    return addr < SIM_EEPROM_BYTES ? S.eeprom[addr] : 0u;
}

/* Overwrite an EEPROM byte (corruption). */
void sim_eeprom_poke(uint32_t addr, uint32_t value)
{
    if (addr < SIM_EEPROM_BYTES) {
        S.eeprom[addr] = (uint8_t)value;
    }
}

/* Make EEPROM writes fail (leave bytes unchanged) or work again. */
void sim_eeprom_fail(int fail)
{
    S.eeprom_fail = fail;
}

/* The status LED now. */
int sim_led(void)
{
    return S.led;
}

/* The gate's state now. */
uint32_t sim_gate_state(void)
{
    return seagr_core_gate_state();
}

/* hal_servo_write_us calls so far. */
uint64_t sim_servo_writes(void)
{
    return S.servo_writes;
}

/* ---- seagr_hal.h ---- */

/* HAL: set a servo pulse from the next 20 ms servo period; out-of-range writes are counted, then clamped. */
void hal_servo_write_us(uint8_t channel, uint16_t pulse_us)
{
    S.servo_writes++;
    if (channel >= SEAGR_SERVO_COUNT || (pulse_us != 0u && (pulse_us < SEAGR_PULSE_MIN_US || pulse_us > SEAGR_PULSE_MAX_US))) {
        S.problems[0]++;
        if (channel >= SEAGR_SERVO_COUNT) {
            return;
        }
        pulse_us = pulse_us < SEAGR_PULSE_MIN_US ? SEAGR_PULSE_MIN_US : SEAGR_PULSE_MAX_US;
    }
    S.pending_us[channel] = pulse_us;
}

/* HAL: a trigger pulse (SIM_TRIG_MIN_US long from now); schedules the echo the target returns (sim_model.h). */
void hal_sonar_trigger(void)
{
    if (S.triggers && S.now_us - S.last_trigger_us < MIN_TRIGGER_GAP_US) {
        S.problems[2]++;
    }
    if (S.triggers && (S.min_gap_us == 0 || S.now_us - S.last_trigger_us < S.min_gap_us)) {
        S.min_gap_us = S.now_us - S.last_trigger_us;
    }
    S.triggers++;
    S.last_trigger_us = S.now_us;
    S.echo_bits = 0;
    S.echo_pending = 0;
    if (S.fault != SIM_FAULT_NONE) {
        return;
    }
    uint32_t width_us = sim_echo_width_us(sim_target_at(&S.target, S.now_us));
    S.echo_pending = 1;
    S.rise_at_us = S.now_us + SIM_TRIG_MIN_US + SIM_ECHO_DELAY_US;
    S.fall_at_us = S.rise_at_us + width_us;
}

/* HAL: echo edges since the last trigger, time-stamped as INT0 would. */
uint8_t hal_sonar_echo(uint32_t *rise_us, uint32_t *fall_us)
{
    if (S.echo_bits & SEAGR_ECHO_ROSE) {
        *rise_us = S.rise_stamp;
    }
    if (S.echo_bits & SEAGR_ECHO_FELL) {
        *fall_us = S.fall_stamp;
    }
    return S.echo_bits;
}

/* HAL: the echo line now. */
bool hal_sonar_echo_level(void)
{
    if (S.fault == SIM_FAULT_STUCK) {
        return true;
    }
    return (S.echo_bits & SEAGR_ECHO_ROSE) && !(S.echo_bits & SEAGR_ECHO_FELL);
}

/* HAL: queue bytes in the 64 B transmit buffer, all or nothing. */
bool hal_serial_write(const uint8_t *data, uint8_t len)
{
    if (S.tx.cap - S.tx.len < len) {
        return false;
    }
    for (uint8_t i = 0; i < len; i++) {
        ring_put(&S.tx, data[i]);
    }
    return true;
}

/* HAL: one byte from the 64 B receive buffer, or -1. */
int16_t hal_serial_read(void)
{
    return (int16_t)ring_get(&S.rx);
}

/* HAL: read an EEPROM byte. */
uint8_t hal_eeprom_read(uint16_t addr)
{
    return addr < SIM_EEPROM_BYTES ? S.eeprom[addr] : 0xFFu;
}

/* HAL: true when no EEPROM write is in progress. */
bool hal_eeprom_ready(void)
{
    return S.now_us >= S.eeprom_busy_until_us;
}

/* HAL: start a 3.4 ms EEPROM byte write (a write while busy is counted). */
void hal_eeprom_write(uint16_t addr, uint8_t value)
{
    if (!hal_eeprom_ready() || addr >= SIM_EEPROM_BYTES) {
        S.problems[1]++;
        return;
    }
    if (!S.eeprom_fail) {
        S.eeprom[addr] = value;
    }
    S.eeprom_addr = addr;
    S.eeprom_writes++;
    S.eeprom_busy_until_us = S.now_us + SIM_EEPROM_WRITE_US;
}

/* HAL: the e-stop loop is closed. */
bool hal_estop_closed(void)
{
    return estop_closed != 0;
}

/* HAL: the status LED. */
void hal_led(bool on)
{
    S.led = on;
}
