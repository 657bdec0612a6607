/* fwsim_main.c: seagr-fwsim, the firmware core on the simulated board behind a pty that seagr-host opens like a serial port. */
#define _DEFAULT_SOURCE
#include <errno.h>     /* errno */
#include <fcntl.h>     /* fcntl, O_NONBLOCK */
#include <math.h>      /* fabs */
#include <poll.h>      /* poll */
#include <pty.h>       /* openpty */
#include <signal.h>    /* sigaction */
#include <stdio.h>     /* printf, fgets */
#include <stdlib.h>    /* strtod, exit */
#include <string.h>    /* strcmp */
#include <termios.h>   /* cfmakeraw */
#include <time.h>      /* clock_gettime */
#include <unistd.h>    /* read, write */
#include "sim_api.h"

#define MAX_SCENARIO 4096
#define LINE_MAX_CHARS 256
#define TICK_US 100u
#define FAST_CHUNK_US 20000u

/* One control command: distance, walk, fault, estop or quit. */
typedef struct command {
    int kind;        /* 'd' distance, 'w' walk, 'f' fault, 'e' estop, 'q' quit */
    double mm;
    uint32_t duration_ms;
    int fault;
    int closed;      /* estop: 1 closed, 0 open */
} command_t;

/* A scenario line: when, and what. */
typedef struct timed {
    uint64_t t_ms;
    command_t cmd;
} timed_t;

static timed_t scenario[MAX_SCENARIO];
static size_t scenario_len;
static volatile sig_atomic_t stop_requested;

/* SIGTERM / SIGINT: leave the main loop. */
static void on_signal(int sig)
{
    (void)sig;
    stop_requested = 1;
}

/* Parse "open" or "closed" (the e-stop loop); -1 for anything else. */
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

/* Parse "distance <mm>", "walk <mm> <ms>", "fault none|noecho|stuck", "estop open|closed", "quit"; NULL or the reason it is wrong. */
static const char *parse_command(char *text, command_t *c)
{
    char *save = NULL;
    char *word = strtok_r(text, " \t\r\n", &save);
    char *a = word ? strtok_r(NULL, " \t\r\n", &save) : NULL;
    char *b = a ? strtok_r(NULL, " \t\r\n", &save) : NULL;
    char *extra = b ? strtok_r(NULL, " \t\r\n", &save) : NULL;
    char *end = NULL;
    if (word == NULL) {
        return "empty command";
    }
    if (strcmp(word, "distance") == 0) {
        if (a == NULL || b != NULL) {
            return "usage: distance <mm>";
        }
        c->kind = 'd';
        c->mm = strtod(a, &end);
        if (*end != '\0' || c->mm < 0.0 || c->mm > 100000.0) {
            return "distance: <mm> must be a number >= 0";
        }
        return NULL;
    }
    if (strcmp(word, "walk") == 0) {
        if (a == NULL || b == NULL || extra != NULL) {
            return "usage: walk <mm> <duration_ms>";
        }
        c->kind = 'w';
        c->mm = strtod(a, &end);
        if (*end != '\0' || c->mm < 0.0 || c->mm > 100000.0) {
            return "walk: <mm> must be a number >= 0";
        }
        double ms = strtod(b, &end);
        if (*end != '\0' || ms < 0.0 || ms > 3.6e6) {
            return "walk: <duration_ms> must be a number of ms >= 0";
        }
        c->duration_ms = (uint32_t)ms;
        return NULL;
    }
    if (strcmp(word, "fault") == 0) {
        if (a == NULL || b != NULL) {
            return "usage: fault none|noecho|stuck";
        }
        c->kind = 'f';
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
        c->kind = 'e';
        c->closed = parse_estop(a);
        if (c->closed < 0 || b != NULL) {
            return "usage: estop open|closed";
        }
        return NULL;
    }
    if (strcmp(word, "quit") == 0) {
        if (a != NULL) {
            return "usage: quit";
        }
        c->kind = 'q';
        return NULL;
    }
    return "unknown command (distance, walk, fault, estop, quit)";
}

/* Load a scenario file of "<t_ms> <command>" lines; exits 2 with file:line: reason on bad input. */
static void load_scenario(const char *path)
{
    FILE *f = fopen(path, "r");
    if (f == NULL) {
        fprintf(stderr, "seagr-fwsim: %s: %s\n", path, strerror(errno));
        exit(2);
    }
    char line[LINE_MAX_CHARS];
    unsigned lineno = 0;
    uint64_t last_ms = 0;
    while (fgets(line, sizeof line, f)) {
        lineno++;
        char *hash = strchr(line, '#');
        if (hash) {
            *hash = '\0';
        }
        char *p = line;
        while (*p == ' ' || *p == '\t') {
            p++;
        }
        if (*p == '\0' || *p == '\n' || *p == '\r') {
            continue;
        }
        char *end = NULL;
        double t = strtod(p, &end);
        if (end == p || t < 0.0 || (*end != ' ' && *end != '\t')) {
            fprintf(stderr, "seagr-fwsim: %s:%u: expected '<t_ms> <command>'\n", path, lineno);
            exit(2);
        }
        if (scenario_len == MAX_SCENARIO) {
            fprintf(stderr, "seagr-fwsim: %s:%u: more than %d lines\n", path, lineno, MAX_SCENARIO);
            exit(2);
        }
        timed_t *s = &scenario[scenario_len];
        const char *why = parse_command(end, &s->cmd);
        if (why) {
            fprintf(stderr, "seagr-fwsim: %s:%u: %s\n", path, lineno, why);
            exit(2);
        }
        s->t_ms = (uint64_t)t;
        if (s->t_ms < last_ms) {
            fprintf(stderr, "seagr-fwsim: %s:%u: times must not decrease\n", path, lineno);
            exit(2);
        }
        last_ms = s->t_ms;
        scenario_len++;
    }
    fclose(f);
}

/* Apply one command; returns 1 for quit. */
static int apply(const command_t *c)
{
    switch (c->kind) {
    case 'd': sim_set_distance_mm(c->mm); return 0;
    case 'w': sim_walk_mm(c->mm, c->duration_ms); return 0;
    case 'f': sim_set_fault(c->fault); return 0;
    case 'e': sim_set_estop_closed(c->closed); return 0;
    default: return 1;
    }
}

/* Monotonic wall clock in microseconds. */
static uint64_t wall_us(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint64_t)ts.tv_sec * 1000000u + (uint64_t)ts.tv_nsec / 1000u;
}

/* Print the usage and exit 2. */
static void usage(void)
{
    fprintf(stderr, "usage: seagr-fwsim [--scenario FILE] [--speed X] [--estop open|closed] [--no-reset-on-open] [--trace]\n");
    exit(2);
}

int main(int argc, char **argv)
{
    const char *scenario_path = NULL;
    double speed = 1.0;
    int reset_on_open = 1, trace = 0, estop_start = 1;
    for (int i = 1; i < argc; i++) {
        if (strcmp(argv[i], "--scenario") == 0 && i + 1 < argc) {
            scenario_path = argv[++i];
        } else if (strcmp(argv[i], "--speed") == 0 && i + 1 < argc) {
            char *end = NULL;
            speed = strtod(argv[++i], &end);
            if (*end != '\0' || speed < 0.0) {
                fprintf(stderr, "seagr-fwsim: --speed needs a number >= 0\n");
                exit(2);
            }
        } else if (strcmp(argv[i], "--estop") == 0 && i + 1 < argc) {
            estop_start = parse_estop(argv[++i]);
            if (estop_start < 0) {
                fprintf(stderr, "seagr-fwsim: --estop needs open or closed\n");
                exit(2);
            }
        } else if (strcmp(argv[i], "--no-reset-on-open") == 0) {
            reset_on_open = 0;
        } else if (strcmp(argv[i], "--trace") == 0) {
            trace = 1;
        } else {
            usage();
        }
    }
    if (scenario_path) {
        load_scenario(scenario_path);
    }
    struct sigaction sa = {0};
    sa.sa_handler = on_signal;
    sigaction(SIGTERM, &sa, NULL);
    sigaction(SIGINT, &sa, NULL);
    signal(SIGPIPE, SIG_IGN);

    int master = -1, slave = -1;
    char name[256];
    if (openpty(&master, &slave, name, NULL, NULL) != 0) {
        fprintf(stderr, "seagr-fwsim: openpty: %s\n", strerror(errno));
        return 1;
    }
    struct termios tio;
    tcgetattr(slave, &tio);
    cfmakeraw(&tio);
    tcsetattr(slave, TCSANOW, &tio);
    close(slave); /* the master reports POLLHUP until a client opens the slave */
    fcntl(master, F_SETFL, fcntl(master, F_GETFL) | O_NONBLOCK);
    printf("PTY %s\n", name);
    fflush(stdout);

    int stdin_open = 1, running = 0, powered = 0, client = 0;
    uint64_t start_sim_us = 0, base_sim_us = 0, base_wall_us = 0;
    size_t next_cmd = 0;
    double last_dist = -1e9;
    static uint8_t out[65536];
    size_t out_len = 0;
    char line[LINE_MAX_CHARS];
    size_t line_len = 0;
    int quit = 0;

    while (!stop_requested && !quit) {
        struct pollfd fds[2] = {{master, POLLIN, 0}, {0, POLLIN, 0}};
        int nfds = stdin_open ? 2 : 1;
        int timeout_ms = (running && speed == 0.0) ? 0 : 1;
        if (out_len && client) {
            fds[0].events |= POLLOUT;
        }
        if (poll(fds, (nfds_t)nfds, timeout_ms) < 0 && errno != EINTR) {
            break;
        }
        int present = !(fds[0].revents & POLLHUP);
        int start = 0;
        if (!reset_on_open && !powered) {
            start = 1;
        } else if (reset_on_open && present && !client) {
            start = 1;
        }
        if (reset_on_open && !present && client) {
            running = 0; /* client gone: held until the next open resets the board */
        }
        client = present;
        if (start) {
            sim_set_estop_closed(estop_start); /* before the core boots: it may read the loop at once */
            if (!powered) {
                sim_power_on(0u, TICK_US);
                powered = 1;
            } else {
                sim_reset();
            }
            sim_set_distance_mm(0.0);
            sim_set_fault(SIM_FAULT_NONE);
            start_sim_us = base_sim_us = sim_now_us();
            base_wall_us = wall_us();
            next_cmd = 0;
            out_len = 0;
            running = 1;
            last_dist = -1e9;
        }
        if (fds[0].revents & POLLIN) {
            uint8_t buf[4096];
            ssize_t n = read(master, buf, sizeof buf);
            if (n > 0 && running) {
                sim_feed(buf, (size_t)n);
            }
        }
        if (stdin_open && (fds[1].revents & (POLLIN | POLLHUP))) {
            char c;
            ssize_t n;
            while ((n = read(0, &c, 1)) == 1) {
                if (c == '\n') {
                    line[line_len] = '\0';
                    command_t cmd;
                    char *p = line;
                    while (*p == ' ' || *p == '\t') {
                        p++;
                    }
                    if (*p != '\0' && *p != '#') {
                        const char *why = parse_command(line, &cmd);
                        if (why) {
                            printf("ERR %s\n", why);
                            fflush(stdout);
                        } else if (apply(&cmd)) {
                            quit = 1;
                        }
                    }
                    line_len = 0;
                    break;
                }
                if (line_len < sizeof line - 1) {
                    line[line_len++] = c;
                }
            }
            if (n == 0) {
                stdin_open = 0;
                if (scenario_path == NULL) {
                    quit = 1;
                }
            }
        }
        if (running && !quit) {
            uint64_t target_us;
            if (speed == 0.0) {
                target_us = sim_now_us() + FAST_CHUNK_US;
            } else {
                target_us = base_sim_us + (uint64_t)((double)(wall_us() - base_wall_us) * speed);
            }
            while (sim_now_us() + TICK_US <= target_us && !quit) {
                uint64_t until = target_us;
                if (next_cmd < scenario_len) {
                    uint64_t at = start_sim_us + scenario[next_cmd].t_ms * 1000u;
                    if (at <= sim_now_us()) {
                        quit = apply(&scenario[next_cmd].cmd);
                        next_cmd++;
                        continue;
                    }
                    if (at < until) {
                        until = at;
                    }
                }
                sim_advance_us(until - sim_now_us() < TICK_US ? TICK_US : until - sim_now_us());
                if (trace) {
                    sim_servo_event_t ev[64];
                    size_t n;
                    while ((n = sim_servo_log(ev, 64)) > 0) {
                        for (size_t i = 0; i < n; i++) {
                            printf("T %llu servo %u %u\n", (unsigned long long)((ev[i].t_us - start_sim_us) / 1000u),
                                   ev[i].channel, ev[i].pulse_us);
                        }
                    }
                    double d = sim_distance_mm();
                    if (fabs(d - last_dist) >= 10.0) {
                        printf("T %llu dist %.0f\n", (unsigned long long)((sim_now_us() - start_sim_us) / 1000u), d);
                        last_dist = d;
                    }
                    fflush(stdout);
                } else {
                    sim_servo_event_t ev[64];
                    while (sim_servo_log(ev, 64) > 0) {
                    }
                }
            }
            if (out_len < sizeof out) {
                out_len += sim_read(out + out_len, sizeof out - out_len);
            }
        }
        if (out_len) {
            if (client) {
                ssize_t n = write(master, out, out_len);
                if (n > 0) {
                    memmove(out, out + n, out_len - (size_t)n);
                    out_len -= (size_t)n;
                }
            } else {
                out_len = 0; /* nobody listening: bytes on an unconnected wire are lost */
            }
        }
    }
    close(master);
    return 0;
}
