/* sim_contract.c: the simulator process contract (sim_contract.h), shared by seagr-fwsim and seagr-simavr. */
#define _DEFAULT_SOURCE
#include "sim_contract.h"

#include <errno.h>     /* errno */
#include <fcntl.h>     /* fcntl, O_NONBLOCK */
#include <math.h>      /* fabs, isfinite */
#include <poll.h>      /* poll */
#include <pty.h>       /* openpty */
#include <signal.h>    /* sigaction */
#include <stdarg.h>    /* va_list */
#include <stdio.h>     /* printf, fgets */
#include <stdlib.h>    /* strtod, exit */
#include <string.h>    /* strcmp, strtok_r */
#include <termios.h>   /* cfmakeraw */
#include <unistd.h>    /* read */

#define LINE_CHARS 256
#define MAX_SCENARIO 4096
#define MAX_HELD 64
#define MAX_MM 100000.0
#define MAX_WALK_MS 3.6e6

/* A scenario line: when (ms after the board's start) and what. */
typedef struct timed {
    double t_ms;
    sim_command_t cmd;
} timed_t;

static const sim_program_t *program;
static sim_options_t options;
static volatile sig_atomic_t signalled;
static int quit_requested;

static timed_t scenario[MAX_SCENARIO];
static size_t scenario_len, scenario_next;

static sim_command_t held[MAX_HELD];  /* given while the board was held: applied at its next start */
static size_t held_len;
static int stdin_open = 1;
static int stdin_flags = -1;   /* stdin's file status flags before O_NONBLOCK (a terminal shares them with the shell) */
static char stdin_line[LINE_CHARS];
static size_t stdin_len;

static int pty_master = -1;
static int client_open;
static int launched;        /* --no-reset-on-open: the board was started at launch */
static unsigned starts;

static double traced_mm;
static int traced_walking;
static int estop_now = 1;   /* the loop as the latest command left it */

/* SIGTERM / SIGINT: end the run at the next check. */
static void on_signal(int sig)
{
    (void)sig;
    signalled = 1;
}

/* Apply a world command on the program's board, noting the e-stop loop's state. */
static void apply(const sim_command_t *c)
{
    if (c->kind == SIM_CMD_ESTOP) {
        estop_now = c->estop_closed;
    }
    program->apply(c);
}

/* After commands: the program traces the target where it is now. */
static void commands_done(void)
{
    if (program->trace_target) {
        program->trace_target();
    }
}

/* One stdout line, flushed. */
void sim_out(const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    vprintf(fmt, ap);
    va_end(ap);
    fputc('\n', stdout);
    fflush(stdout);
}

/* Print the usage and exit 2. */
static void usage(const char *prog, const char *why)
{
    fprintf(stderr, "%s: %s\nusage: %s %s (and the program's own options, see its README)\n", prog, why, prog,
            SIM_OPTIONS_USAGE);
    exit(2);
}

/* The contract's defaults. */
void sim_options_init(sim_options_t *o)
{
    o->scenario_path = NULL;
    o->speed = 1.0;
    o->estop_closed = 1;
    o->reset_on_open = 1;
    o->trace = 0;
}

/* A whole-token finite number. */
static int parse_number(const char *s, double *v)
{
    char *end = NULL;
    if (s == NULL) {
        return 0;
    }
    errno = 0;
    *v = strtod(s, &end);
    return errno == 0 && end != s && *end == '\0' && isfinite(*v);
}

/* "open" or "closed": 0 or 1; -1 for anything else. */
static int parse_estop(const char *word)
{
    if (word != NULL && strcmp(word, "closed") == 0) {
        return 1;
    }
    if (word != NULL && strcmp(word, "open") == 0) {
        return 0;
    }
    return -1;
}

/* Take one contract option. */
int sim_options_take(sim_options_t *o, const char *prog, int argc, char **argv, int *i)
{
    const char *a = argv[*i];
    const char *v = *i + 1 < argc ? argv[*i + 1] : NULL;
    if (strcmp(a, "--scenario") == 0) {
        if (v == NULL) {
            usage(prog, "--scenario needs a file");
        }
        o->scenario_path = v;
    } else if (strcmp(a, "--speed") == 0) {
        if (!parse_number(v, &o->speed) || o->speed < 0.0) {
            usage(prog, "--speed needs a number >= 0");
        }
    } else if (strcmp(a, "--estop") == 0) {
        o->estop_closed = parse_estop(v);
        if (o->estop_closed < 0) {
            usage(prog, "--estop needs open or closed");
        }
    } else if (strcmp(a, "--no-reset-on-open") == 0) {
        o->reset_on_open = 0;
        return 1;
    } else if (strcmp(a, "--trace") == 0) {
        o->trace = 1;
        return 1;
    } else {
        return 0;
    }
    (*i)++;
    return 1;
}

/* Parse "distance <mm>", "walk <mm> <ms>", "fault none|noecho|stuck", "estop open|closed", "stats", "quit". */
const char *sim_command_parse(const char *text, sim_command_t *c)
{
    char buf[LINE_CHARS];
    snprintf(buf, sizeof buf, "%s", text);
    char *save = NULL;
    char *word = strtok_r(buf, " \t\r\n", &save);
    char *a = word ? strtok_r(NULL, " \t\r\n", &save) : NULL;
    char *b = a ? strtok_r(NULL, " \t\r\n", &save) : NULL;
    char *extra = b ? strtok_r(NULL, " \t\r\n", &save) : NULL;
    double ms = 0.0;
    memset(c, 0, sizeof *c);
    if (word == NULL) {
        return "empty command";
    }
    if (strcmp(word, "distance") == 0) {
        c->kind = SIM_CMD_DISTANCE;
        if (a == NULL || b != NULL) {
            return "usage: distance <mm>";
        }
        if (!parse_number(a, &c->mm) || c->mm < 0.0 || c->mm > MAX_MM) {
            return "distance: <mm> must be a number >= 0";
        }
        return NULL;
    }
    if (strcmp(word, "walk") == 0) {
        c->kind = SIM_CMD_WALK;
        if (a == NULL || b == NULL || extra != NULL) {
            return "usage: walk <mm> <duration_ms>";
        }
        if (!parse_number(a, &c->mm) || c->mm < 0.0 || c->mm > MAX_MM) {
            return "walk: <mm> must be a number >= 0";
        }
        if (!parse_number(b, &ms) || ms < 0.0 || ms > MAX_WALK_MS) {
            return "walk: <duration_ms> must be a number of ms >= 0";
        }
        c->duration_ms = (uint32_t)ms;
        return NULL;
    }
    if (strcmp(word, "fault") == 0) {
        c->kind = SIM_CMD_FAULT;
        if (a == NULL || b != NULL) {
            return "usage: fault none|noecho|stuck";
        }
        if (strcmp(a, "none") == 0) {
            c->fault = SIM_FAULT_NONE;
        } else if (strcmp(a, "noecho") == 0) {
            c->fault = SIM_FAULT_NOECHO;
        } else if (strcmp(a, "stuck") == 0) {
            c->fault = SIM_FAULT_STUCK;
        } else {
            return "fault: expected none, noecho or stuck";
        }
        return NULL;
    }
    if (strcmp(word, "estop") == 0) {
        c->kind = SIM_CMD_ESTOP;
        c->estop_closed = parse_estop(a);
        if (c->estop_closed < 0 || b != NULL) {
            return "usage: estop open|closed";
        }
        return NULL;
    }
    if (strcmp(word, "stats") == 0 || strcmp(word, "quit") == 0) {
        c->kind = word[0] == 's' ? SIM_CMD_STATS : SIM_CMD_QUIT;
        return a == NULL ? NULL : word[0] == 's' ? "usage: stats" : "usage: quit";
    }
    return "unknown command (distance, walk, fault, estop, stats, quit)";
}

/* A line with nothing but blanks or a # comment. */
static int blank(const char *line)
{
    const char *p = line + strspn(line, " \t\r\n");
    return *p == '\0' || *p == '#';
}

/* Load `<t_ms> <command>` lines (times never decreasing, # comments); exits 2 with FILE:LINE: problem. */
static void load_scenario(const char *path)
{
    FILE *f = fopen(path, "r");
    if (f == NULL) {
        fprintf(stderr, "%s: %s: %s\n", program->name, path, strerror(errno));
        exit(2);
    }
    char line[LINE_CHARS];
    unsigned lineno = 0;
    double last_ms = 0.0;
    while (fgets(line, sizeof line, f)) {
        lineno++;
        char *hash = strchr(line, '#');
        if (hash) {
            *hash = '\0';
        }
        if (blank(line)) {
            continue;
        }
        char *p = line + strspn(line, " \t");
        char *end = NULL;
        double t = strtod(p, &end);
        const char *why = NULL;
        if (end == p || !isfinite(t) || t < 0.0 || (*end != ' ' && *end != '\t')) {
            why = "expected '<t_ms> <command>'";
        } else if (scenario_len == MAX_SCENARIO) {
            why = "too many lines (4096 at most)";
        } else if (t < last_ms) {
            why = "times must not decrease";
        } else {
            why = sim_command_parse(end, &scenario[scenario_len].cmd);
        }
        if (why) {
            fprintf(stderr, "%s: %s:%u: %s\n", program->name, path, lineno, why);
            exit(2);
        }
        scenario[scenario_len++].t_ms = t;
        last_ms = t;
    }
    fclose(f);
}

/* At exit: give stdin back its blocking mode (the shell of an interactive run would see EAGAIN otherwise). */
static void restore_stdin(void)
{
    if (stdin_flags >= 0) {
        fcntl(0, F_SETFL, stdin_flags);
    }
}

/* Register the program, load the scenario, set up stdin and signals. */
void sim_contract_init(const sim_program_t *prog, const sim_options_t *opt)
{
    program = prog;
    options = *opt;
    estop_now = options.estop_closed;
    if (options.scenario_path) {
        load_scenario(options.scenario_path);
    }
    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_signal;
    sigaction(SIGTERM, &sa, NULL);
    sigaction(SIGINT, &sa, NULL);
    signal(SIGPIPE, SIG_IGN);
    stdin_flags = fcntl(0, F_GETFL);
    if (stdin_flags >= 0) {
        fcntl(0, F_SETFL, stdin_flags | O_NONBLOCK);  /* a partial line must never stall the board */
        atexit(restore_stdin);
    }
}

/* The registered options. */
const sim_options_t *sim_contract_options(void)
{
    return &options;
}

/* Whether the run is over. */
int sim_contract_done(void)
{
    return quit_requested || signalled;
}

/* End the run. */
void sim_contract_quit(void)
{
    quit_requested = 1;
}

/* Open the pty and announce it. */
int sim_pty_open(void)
{
    int slave = -1;
    char name[256];
    struct termios tio;
    if (openpty(&pty_master, &slave, name, NULL, NULL) != 0) {
        fprintf(stderr, "%s: openpty: %s\n", program->name, strerror(errno));
        exit(2);
    }
    tcgetattr(slave, &tio);
    cfmakeraw(&tio);
    cfsetispeed(&tio, B115200);
    cfsetospeed(&tio, B115200);
    tcsetattr(slave, TCSANOW, &tio);
    close(slave);  /* from now on POLLHUP on the master means: no client has the port open */
    fcntl(pty_master, F_SETFL, fcntl(pty_master, F_GETFL) | O_NONBLOCK);
    sim_out("PTY %s", name);
    return pty_master;
}

/* Look at the port (never waits: with no client the master reports POLLHUP at once). */
enum sim_board_action sim_pty_update(void)
{
    struct pollfd p = {pty_master, POLLIN, 0};
    int open_now = poll(&p, 1, 0) >= 0 && !(p.revents & POLLHUP);
    int opened = open_now && !client_open;
    int closed = !open_now && client_open;
    client_open = open_now;
    if (!options.reset_on_open) {
        if (!launched) {
            launched = 1;
            return SIM_BOARD_START;
        }
        return SIM_BOARD_KEEP;
    }
    return opened ? SIM_BOARD_START : closed ? SIM_BOARD_HOLD : SIM_BOARD_KEEP;
}

/* Whether a client has the port. */
int sim_pty_client(void)
{
    return client_open;
}

/* The world kept (a reset is the board's, not the scene's), the held commands applied, the scenario rewound. */
void sim_board_started(void)
{
    traced_mm = 0.0;
    traced_walking = 0;
    starts++;
    scenario_next = 0;
    for (size_t i = 0; i < held_len; i++) {
        apply(&held[i]);
    }
    held_len = 0;
    commands_done();
}

/* Act on one control line from stdin. */
static void control_line(const char *line, int running)
{
    sim_command_t c;
    if (blank(line)) {
        return;
    }
    const char *why = sim_command_parse(line, &c);
    if (why) {
        sim_out("ERR %s", why);
    } else if (c.kind == SIM_CMD_QUIT) {
        quit_requested = 1;
    } else if (c.kind == SIM_CMD_STATS) {
        sim_print_stats();
    } else if (running) {
        apply(&c);
        commands_done();
    } else if (held_len == MAX_HELD) {
        sim_out("ERR %d commands already wait for a client to open the port", MAX_HELD);
    } else {
        held[held_len++] = c;
    }
}

/* Read stdin without blocking; act on every complete line. */
void sim_control_pump(int running)
{
    char buf[512];
    ssize_t n;
    while (stdin_open && !quit_requested && (n = read(0, buf, sizeof buf)) != 0) {
        if (n < 0) {
            if (errno != EAGAIN && errno != EWOULDBLOCK && errno != EINTR) {
                n = 0;  /* a broken stdin counts as its end */
                break;
            }
            return;
        }
        for (ssize_t i = 0; i < n && !quit_requested; i++) {
            if (buf[i] != '\n') {
                if (stdin_len < sizeof stdin_line - 1) {
                    stdin_line[stdin_len++] = buf[i];
                }
                continue;
            }
            stdin_line[stdin_len] = '\0';
            stdin_len = 0;
            control_line(stdin_line, running);
        }
    }
    if (stdin_open && !quit_requested) {
        stdin_open = 0;
        if (options.scenario_path == NULL) {
            fprintf(stderr, "%s: end of stdin: quitting\n", program->name);
            quit_requested = 1;
        } else {
            fprintf(stderr, "%s: end of stdin: the scenario goes on (its quit, SIGTERM or SIGINT ends it)\n",
                    program->name);
        }
    }
}

/* The stdin fd while open. */
int sim_control_fd(void)
{
    return stdin_open ? 0 : -1;
}

/* Wait (held) for stdin or the next look at the port. */
void sim_wait_held(void)
{
    struct pollfd p = {0, POLLIN, 0};
    if (stdin_open) {
        poll(&p, 1, SIM_HELD_POLL_MS);
        sim_control_pump(0);
    } else {
        poll(NULL, 0, SIM_HELD_POLL_MS);
    }
}

/* The next scenario command's time in us after the start, rounded up (it is due from then on). */
int sim_scenario_next_us(uint64_t *t_us)
{
    if (scenario_next >= scenario_len) {
        return 0;
    }
    *t_us = (uint64_t)ceil(scenario[scenario_next].t_ms * 1000.0);
    return 1;
}

/* Run the scenario commands due by now_ms. */
void sim_scenario_run_due(double now_ms)
{
    int ran = 0;
    while (scenario_next < scenario_len && scenario[scenario_next].t_ms <= now_ms + 1e-6 && !quit_requested) {
        const sim_command_t *c = &scenario[scenario_next++].cmd;
        if (c->kind == SIM_CMD_QUIT) {
            quit_requested = 1;
        } else if (c->kind == SIM_CMD_STATS) {
            sim_print_stats();
        } else {
            apply(c);
            ran = 1;
        }
    }
    if (ran) {
        commands_done();
    }
}

/* A servo trace line. */
void sim_trace_servo(double t_ms, unsigned channel, unsigned pulse_us)
{
    if (options.trace) {
        sim_out("T %ld servo %u %u", (long)t_ms, channel, pulse_us);
    }
}

/* A target trace line when it moved 10 mm or more, or where a walk ended. */
void sim_trace_target(double t_ms, double mm, int walking)
{
    int walk_ended = traced_walking && !walking && mm != traced_mm;
    traced_walking = walking;
    if (fabs(mm - traced_mm) >= 10.0 || walk_ended) {
        if (options.trace) {
            sim_out("T %ld dist %.0f", (long)t_ms, mm);
        }
        traced_mm = mm;
    }
}

/* One M line. */
void sim_stat(const char *name, const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    printf("M %s ", name);
    vprintf(fmt, ap);
    va_end(ap);
    fputc('\n', stdout);
}

/* Every measurement, the servo lines last. */
void sim_print_stats(void)
{
    sim_stats_t s;
    memset(&s, 0, sizeof s);
    program->fill_stats(&s);
    sim_stat("sim_ms", "%ld", (long)s.sim_ms);
    sim_stat("resets", "%u", starts > 0 ? starts - 1u : 0u);
    sim_stat("estop_closed", "%d", estop_now);
    sim_stat("sonar_pings", "%llu", (unsigned long long)s.sonar_pings);
    sim_stat("sonar_echoes", "%llu", (unsigned long long)s.sonar_echoes);
    sim_stat("uart_rx_bytes", "%llu", (unsigned long long)s.uart_rx_bytes);
    sim_stat("uart_tx_bytes", "%llu", (unsigned long long)s.uart_tx_bytes);
    if (program->print_extra_stats) {
        program->print_extra_stats();
    }
    for (int ch = 0; ch < SIM_SERVOS; ch++) {
        char name[32];
        snprintf(name, sizeof name, "servo%d_pulses", ch);
        sim_stat(name, "%u", s.servo_pulses[ch]);
        snprintf(name, sizeof name, "servo%d_min_us", ch);
        sim_stat(name, "%d", s.servo_min_us[ch]);
        snprintf(name, sizeof name, "servo%d_max_us", ch);
        sim_stat(name, "%d", s.servo_max_us[ch]);
    }
    fflush(stdout);
}
