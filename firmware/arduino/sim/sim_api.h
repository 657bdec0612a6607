/* sim_api.h: the native simulator's control API (virtual clock, sonar target, UART, servos, EEPROM), used by tests via ctypes and by seagr-fwsim. */
#ifndef SIM_API_H
#define SIM_API_H

#include <stddef.h>  /* size_t */
#include <stdint.h>  /* uint64_t ... */

#include "sim_model.h" /* SIM_FAULT_*, the target and echo timing */

#define SIM_EEPROM_BYTES 1024u       /* ATmega328P */
#define SIM_EEPROM_WRITE_US 3400u    /* one EEPROM byte write on the ATmega328P (datasheet: 3.3 ms) */
#define SIM_UART_TX_FIFO 64u         /* the board's transmit ring buffer */
#define SIM_UART_RX_FIFO 64u         /* the board's receive ring buffer */
#define SIM_UART_BYTE_NS 86806u      /* one 8N1 byte at 115200 baud */

/* A change of a servo's pulse width, in effect from t_us (simulated time). */
typedef struct sim_servo_event {
    uint64_t t_us;
    uint32_t channel;
    uint32_t pulse_us;
} sim_servo_event_t;

/* A gate transition observed through seagr_core_gate_hook. */
typedef struct sim_transition {
    uint64_t t_us;
    uint32_t from;
    uint32_t to;
} sim_transition_t;

/* Power on: blank EEPROM, simulated time 0, the core's clock starting at clock_offset_us (to test wrap-around),
 * the core ticked every tick_us; the core starts (boot HELLO). */
void sim_power_on(uint32_t clock_offset_us, uint32_t tick_us);

/* Reset the board (as opening the port does on an Uno): EEPROM and clock kept, UART buffers emptied, core restarted. */
void sim_reset(void);

/* Run the simulation for us microseconds of simulated time. */
void sim_advance_us(uint64_t us);

/* Simulated time since power on. */
uint64_t sim_now_us(void);

/* The sonar target: distance from now on (0 or > 4000 mm: nothing in range, the ~38 ms out-of-range echo). */
void sim_set_distance_mm(double mm);

/* Move the target linearly to mm over duration_ms from now. */
void sim_walk_mm(double mm, uint32_t duration_ms);

/* The target's distance now. */
double sim_distance_mm(void);

/* Sonar fault: SIM_FAULT_NONE, _NOECHO (never an echo) or _STUCK (echo line stuck high). */
void sim_set_fault(int kind);

/* The e-stop loop on D7: 1 closed (pin held low by the normally-closed button), 0 open (the pull-up reads high).
 * Kept across power-on and reset (it is wiring outside the board); closed until set. */
void sim_set_estop_closed(int closed);

/* Bytes from the host: queued and delivered to the board's receive buffer at the wire rate; returns bytes queued. */
size_t sim_feed(const uint8_t *data, size_t n);

/* Bytes the board has put on the wire so far (up to max); returns how many were copied. */
size_t sim_read(uint8_t *out, size_t max);

/* A servo's pulse width in effect now (0 = no pulses). */
uint32_t sim_servo_us(uint32_t channel);

/* Pop up to max servo pulse changes, oldest first. */
size_t sim_servo_log(sim_servo_event_t *out, size_t max);

/* Pop up to max gate transitions, oldest first. */
size_t sim_transitions(sim_transition_t *out, size_t max);

/* Problems the HAL saw: 0 servo writes outside 500..2500 us or to a bad channel, 1 EEPROM writes while busy,
 * 2 trigger pulses closer than 30 ms, 3 bytes lost to a full receive buffer, 4 gate transitions refused by the table,
 * 5 log entries lost (log full). */
uint32_t sim_problem(uint32_t which);

/* Trigger pulses sent, echoes returned, and the shortest spacing seen between two triggers (us; 0 before two). */
uint32_t sim_triggers(void);
uint32_t sim_echoes(void);
uint64_t sim_min_trigger_gap_us(void);

/* EEPROM access for tests: read, overwrite (corrupt), and make writes fail (they leave the byte unchanged). */
uint32_t sim_eeprom_read(uint32_t addr);
void sim_eeprom_poke(uint32_t addr, uint32_t value);
void sim_eeprom_fail(int fail);

/* EEPROM byte writes started since power on. A reset during a write leaves that byte erased (0xFF). */
uint64_t sim_eeprom_writes(void);

/* Status LED, gate state now, and the number of hal_servo_write_us calls so far. */
int sim_led(void);
uint32_t sim_gate_state(void);
uint64_t sim_servo_writes(void);

#endif /* SIM_API_H */
