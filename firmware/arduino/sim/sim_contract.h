/* sim_contract.h: the simulator process contract, one implementation linked into seagr-fwsim and seagr-simavr: options, control commands, scenario files, the pty and its reset on open, the stdin control channel, trace and stats lines. */
#ifndef SIM_CONTRACT_H
#define SIM_CONTRACT_H

#include <stdint.h>    /* uint64_t, uint32_t */
#include "sim_model.h" /* SIM_FAULT_* */

#define SIM_OPTIONS_USAGE "[--scenario FILE] [--speed X] [--estop open|closed] [--no-reset-on-open] [--trace]"
#define SIM_SERVOS 6          /* channels in the order of enum seagr_servo */
#define SIM_HELD_POLL_MS 20   /* a board held in reset looks for a client (and stdin) this often */

/* The contract's start options. */
typedef struct sim_options {
    const char *scenario_path;  /* --scenario FILE: `<t_ms> <command>` lines, replayed from t = 0 at every start */
    double speed;               /* --speed X: 1 real time (default), 0 as fast as possible */
    int estop_closed;           /* --estop open|closed: the e-stop loop at every start (default closed) */
    int reset_on_open;          /* 1: held until a client opens the pty, reset at each open; 0: --no-reset-on-open */
    int trace;                  /* --trace: `T` lines */
} sim_options_t;

/* What a control command is. */
typedef enum sim_command_kind {
    SIM_CMD_DISTANCE, SIM_CMD_WALK, SIM_CMD_FAULT, SIM_CMD_ESTOP, SIM_CMD_STATS, SIM_CMD_QUIT
} sim_command_kind_t;

/* One control command, from stdin or a scenario line. */
typedef struct sim_command {
    sim_command_kind_t kind;
    double mm;             /* distance, walk: the target's distance */
    uint32_t duration_ms;  /* walk */
    int fault;             /* fault: SIM_FAULT_NONE, _NOECHO, _STUCK */
    int estop_closed;      /* estop: 1 closed, 0 open */
} sim_command_t;

/* The figures every `stats` reports (the program fills them). */
typedef struct sim_stats {
    double sim_ms;                       /* simulated time since the board's latest start */
    uint64_t sonar_pings, sonar_echoes;  /* trigger pulses accepted, echoes returned */
    uint64_t uart_rx_bytes, uart_tx_bytes;
    uint32_t servo_pulses[SIM_SERVOS];   /* pulses (20 ms servo periods with a pulse) per channel */
    int servo_min_us[SIM_SERVOS], servo_max_us[SIM_SERVOS];  /* shortest and longest pulse, 0 = none */
} sim_stats_t;

/* The program's side of the contract. */
typedef struct sim_program {
    const char *name;                          /* for messages: "seagr-fwsim" */
    void (*apply)(const sim_command_t *c);     /* distance, walk, fault or estop on the running board */
    void (*fill_stats)(sim_stats_t *s);        /* the common figures */
    void (*print_extra_stats)(void);           /* the program's own `M` lines (may be NULL) */
    void (*trace_target)(void);                /* after commands: sim_trace_target with the target now (may be NULL) */
} sim_program_t;

/* The defaults: no scenario, speed 1, e-stop closed, reset on open, no trace. */
void sim_options_init(sim_options_t *o);

/* Take argv[*i] (and its value, advancing *i) when it is a contract option: 1; 0 when it is not one.
 * A bad or missing value exits 2 with the usage. */
int sim_options_take(sim_options_t *o, const char *prog, int argc, char **argv, int *i);

/* Parse one command line; NULL, or why it is wrong. */
const char *sim_command_parse(const char *text, sim_command_t *c);

/* Register the program and its options; load and check the scenario (exits 2 with `FILE:LINE: problem`);
 * stdin without blocking; SIGTERM and SIGINT end the run, SIGPIPE is ignored. */
void sim_contract_init(const sim_program_t *prog, const sim_options_t *opt);

/* The options given to sim_contract_init. */
const sim_options_t *sim_contract_options(void);

/* True once quit, end of stdin without a scenario, SIGTERM or SIGINT ended the run. */
int sim_contract_done(void);

/* End the run (the program's own fatal condition). */
void sim_contract_quit(void);

/* Open the pty (raw, 115200) and print `PTY <path>` as the first stdout line; the master fd. Exits 2 on failure. */
int sim_pty_open(void);

/* What the board must do now that sim_pty_update looked at the port. */
enum sim_board_action { SIM_BOARD_KEEP, SIM_BOARD_START, SIM_BOARD_HOLD };

/* Look at the port without waiting: START when a client opened it (or at launch with --no-reset-on-open),
 * HOLD when the client closed it (reset on open), KEEP otherwise. */
enum sim_board_action sim_pty_update(void);

/* Whether a client has the port open now (as of the latest sim_pty_update). */
int sim_pty_client(void);

/* The program has just (re)started its board, at its t = 0: the world stays as it was (the target and its walk,
 * the fault, the e-stop loop: at launch nobody in front, no fault, the loop as --estop), commands typed while
 * it was held are applied, the scenario rewinds. */
void sim_board_started(void);

/* Read what stdin has and act on every complete line at once: ERR for a bad one, quit and stats straight
 * away, other commands applied when `running`, else kept for the next start. EOF is said on stderr. */
void sim_control_pump(int running);

/* The stdin fd while it is open (for a program's own poll), else -1. */
int sim_control_fd(void);

/* A held board: wait up to SIM_HELD_POLL_MS for stdin, then pump it. */
void sim_wait_held(void);

/* The time of the next scenario command in us after the start (rounded up): 1 and *t_us, or 0 when none is left. */
int sim_scenario_next_us(uint64_t *t_us);

/* Run every scenario command due at or before now_ms (simulated time since the start). */
void sim_scenario_run_due(double now_ms);

/* --trace: `T <t_ms> servo <channel> <pulse_us>` (0 = pulses stopped). */
void sim_trace_servo(double t_ms, unsigned channel, unsigned pulse_us);

/* --trace: `T <t_ms> dist <mm>` when the target moved 10 mm or more since the last such line, or a walk ended. */
void sim_trace_target(double t_ms, double mm, int walking);

/* One `M <name> <value>` line (value printed with fmt). */
void sim_stat(const char *name, const char *fmt, ...) __attribute__((format(printf, 2, 3)));

/* Every measurement as `M` lines: sim_ms, resets, estop_closed, sonar_pings, sonar_echoes, uart_rx_bytes,
 * uart_tx_bytes, the program's own, then servo<N>_pulses|min_us|max_us; `M servo5_max_us` is the last line. */
void sim_print_stats(void);

/* One stdout line, flushed (the contract's channel: PTY, T, M, ERR lines). */
void sim_out(const char *fmt, ...) __attribute__((format(printf, 1, 2)));

#endif /* SIM_CONTRACT_H */
