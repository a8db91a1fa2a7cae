/* A simulated board around the rtdsp core: a pseudo-terminal for the UART, a valve and
 * cylinder reduced to what a position hold sees below the hydraulic mode (the spool's
 * first-order lag, the piston an integrator x' = K_v (i_spool + bias), end stops), an
 * encoder of the given resolution, and the loop on absolute deadlines of CLOCK_MONOTONIC.
 *
 *   rtdsp-sim --resolution-m 1e-5 --stroke-m 0.075 --rated-a 0.02 ... (every rt_params field,
 *             and --kv-m-s-per-a, --spool-s, --bias-a, --x0-m, --duration-s, --sched-fifo PRIO)
 *
 * Prints `dsp: event=ready transport=serial port=/dev/pts/N ...` as the Python virtual DSP
 * does, `dsp: event=state ...` on each state change and `dsp: event=exit ...` at the end.
 */
#define _GNU_SOURCE
#include "rtdsp.h"

#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <sched.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#ifndef RT_BREAK
#define RT_BREAK 0
#endif

static volatile sig_atomic_t stop_requested;
static void on_signal(int sig) { (void)sig; stop_requested = 1; }

typedef struct {
    double kv, spool_s, bias_a, x0_m, duration_s, sched_fifo;
} plant_opts;

typedef struct {
    int fd;
    uint8_t buf[64];
    size_t n;
    int synced, overrun;
} uart;

static void uart_send(void *ctx, uint8_t cmd_id, const uint8_t *payload, size_t len) {
    uart *u = ctx;
    uint8_t out[RT_MAX_WIRE + 4];
    size_t n = rt_serial_frame(cmd_id, payload, len, out);
    if (write(u->fd, out, n) < 0 && errno != EAGAIN) { /* no reader: the frame is gone */ }
}

static void uart_frame(rt_device *d, const uint8_t *frame, size_t n) {
    uint8_t raw[RT_MAX_WIRE];
    int m = n > RT_MAX_WIRE ? -1 : rt_cobs_decode(frame, n, raw, sizeof raw);
    if (m < 3 || (rt_crc16(raw, (size_t)m) != 0 && RT_BREAK != 2)) {
        rt_rx_error(d);
        return;
    }
    rt_receive(d, raw[0], raw + 1, (size_t)m - 3);
}

/* Drop bytes up to the first 0x00, then one frame per 0x00 (docs/protocol.md, "Serial"). */
static void uart_poll(uart *u, rt_device *d) {
    uint8_t in[512];
    ssize_t got;
    while ((got = read(u->fd, in, sizeof in)) > 0) {
        for (ssize_t i = 0; i < got; i++) {
            if (in[i] != 0) {
                if (u->n < sizeof u->buf)
                    u->buf[u->n++] = in[i];
                else
                    u->overrun = 1;
                continue;
            }
            if (u->synced && (u->overrun || u->n > RT_MAX_WIRE))
                rt_rx_error(d);
            else if (u->synced && u->n > 0)
                uart_frame(d, u->buf, u->n);
            u->synced = 1;
            u->n = 0;
            u->overrun = 0;
        }
    }
}

static int open_pty(char *path, size_t cap, int *keep) {
    int fd = posix_openpt(O_RDWR | O_NOCTTY | O_NONBLOCK);
    if (fd < 0 || grantpt(fd) || unlockpt(fd) || ptsname_r(fd, path, cap))
        return -1;
    *keep = open(path, O_RDWR | O_NOCTTY);     /* held open: raw, and no EIO between hosts */
    struct termios t;
    if (*keep < 0 || tcgetattr(*keep, &t))
        return -1;
    cfmakeraw(&t);
    tcsetattr(*keep, TCSANOW, &t);
    return fd;
}

static int parse(int argc, char **argv, rt_params *p, plant_opts *o) {
    struct { const char *name; double *dst; } nums[] = {
        {"--resolution-m", &p->resolution_m}, {"--watchdog-s", &p->watchdog_s},
        {"--feedback-hz", &p->feedback_rate_hz}, {"--heartbeat-hz", &p->heartbeat_rate_hz},
        {"--safe-current-a", &p->safe_current_a}, {"--rated-a", &p->rated_current_a},
        {"--loop-hz", &p->loop_rate_hz}, {"--stroke-m", &p->stroke_m}, {"--kp", &p->hold_kp_a_per_m},
        {"--ki", &p->hold_ki_a_per_m_s}, {"--limit-a", &p->hold_limit_a},
        {"--center-rate", &p->center_rate_m_s}, {"--kv-m-s-per-a", &o->kv}, {"--spool-s", &o->spool_s},
        {"--bias-a", &o->bias_a}, {"--x0-m", &o->x0_m}, {"--duration-s", &o->duration_s},
        {"--sched-fifo", &o->sched_fifo}};
    for (int i = 1; i + 1 < argc; i += 2) {
        int found = 0;
        for (size_t k = 0; k < sizeof nums / sizeof nums[0]; k++)
            if (!strcmp(argv[i], nums[k].name)) {
                *nums[k].dst = strtod(argv[i + 1], NULL);
                found = 1;
            }
        if (!strcmp(argv[i], "--node"))
            p->node_id = atoi(argv[i + 1]), found = 1;
        if (!strcmp(argv[i], "--action"))
            p->safe_action = atoi(argv[i + 1]), found = 1;
        if (!found) {
            fprintf(stderr, "rtdsp-sim: unknown option %s\n", argv[i]);
            return -1;
        }
    }
    return (argc % 2 == 1 && p->loop_rate_hz > 0 && p->resolution_m > 0) ? 0 : -1;
}

static double now_s(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + ts.tv_nsec * 1e-9;
}

static void sleep_until(double t) {
    struct timespec ts = {(time_t)t, (long)((t - floor(t)) * 1e9)};
    while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, NULL) == EINTR && !stop_requested) {}
}

static const char *STATES[] = {"IDLE", "ENABLED", "SAFE_FAULT"};

int main(int argc, char **argv) {
    rt_params p = {1e-5, 0.1, 1000, 10, 0, 0.02, 1000, 0.075, 1, RT_HOLD, 0, 0, 0, 0.01};
    plant_opts o = {0.00789 / 1e-3, 0.002, 0.0, 0.0375, 0.0, 0.0};
    if (parse(argc, argv, &p, &o)) {
        fprintf(stderr, "usage: rtdsp-sim [--NAME VALUE]... (see sim_main.c)\n");
        return 2;
    }
    char path[128];
    int keep = -1;
    uart u = {0};
    if ((u.fd = open_pty(path, sizeof path, &keep)) < 0) {
        perror("rtdsp-sim: pty");
        return 2;
    }
    if (o.sched_fifo > 0) {     /* as a board's firmware runs: not preempted by the host's work */
        struct sched_param sp = {.sched_priority = (int)o.sched_fifo};
        if (sched_setscheduler(0, SCHED_FIFO, &sp))
            fprintf(stderr, "rtdsp-sim: SCHED_FIFO refused (%s); running without\n", strerror(errno));
    }
    signal(SIGTERM, on_signal);
    signal(SIGINT, on_signal);
    rt_device d;
    rt_init(&d, &p, uart_send, &u);
    printf("dsp: event=ready transport=serial port=%s node=%d loop_hz=%g feedback_hz=%g heartbeat_hz=%g "
           "watchdog_s=%g firmware=c break=%d\n", path, p.node_id, p.loop_rate_hz, p.feedback_rate_hz,
           p.heartbeat_rate_hz, p.watchdog_s, RT_BREAK);
    fflush(stdout);
    double T = 1.0 / p.loop_rate_hz, x = o.x0_m, spool = 0.0, t0 = now_s();
    long fb_div = lround(p.loop_rate_hz / p.feedback_rate_hz), hb_div = lround(p.loop_rate_hz / p.heartbeat_rate_hz);
    long overruns = 0;
    int shown = d.state;
    while (!stop_requested && (o.duration_s <= 0 || now_s() - t0 < o.duration_s)) {
        uart_poll(&u, &d);
        int64_t target = (int64_t)floor((now_s() - t0) / T + 1e-6) + 1, steps = target - d.period;
        if (steps > 50) {               /* far behind: skip ahead, as the Python DSP does */
            d.period += steps - 50;
            steps = 50;
        }
        overruns += steps > 1;
        for (int64_t k = 0; k < steps; k++) {
            long counts = lround(x / p.resolution_m);
            if (k == steps - 1 && d.period % fb_div == 0)
                rt_send_feedback(&d, counts);
            rt_period(&d, counts, x <= 0.0 || x >= p.stroke_m);
            spool += (d.current_a - spool) * (1.0 - exp(-T / o.spool_s));
            x = fmin(p.stroke_m, fmax(0.0, x + o.kv * (spool + o.bias_a) * T));
            d.period++;
            if (k == steps - 1 && d.period % hb_div == 0)
                rt_send_heartbeat(&d);
        }
        if (d.state != shown) {
            printf("dsp: event=state state=%s t_s=%.6f faults=%d\n", STATES[d.state], d.period * T,
                   d.latched | d.live);
            fflush(stdout);
            shown = d.state;
        }
        sleep_until(t0 + (double)d.period * T);
    }
    printf("dsp: event=exit rx_ok=%u rx_errors=%u watchdog_trips=%u overruns=%ld plant_periods=%lld\n",
           d.rx_ok, d.rx_errors, d.watchdog_trips, overruns, (long long)d.period);
    close(u.fd);
    close(keep);
    return 0;
}
