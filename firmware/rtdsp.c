/* rtdsp: the device side of the rtctl wire protocol (docs/protocol.md), the C reference.
 *
 * RT_BREAK selects a rule to break (conformance tests only; 0 = none):
 *   1 framing    FEEDBACK one byte too long       2 crc        frames with a bad CRC accepted
 *   3 sequence   a repeated seq feeds the watchdog 4 watchdog   trips at twice the watchdog time
 *   5 latch      enable = 1 leaves SAFE_FAULT      6 faults     overcurrent not flagged
 *   7 heartbeat  lock output never asserted        8 safe       hold target kept from power-up
 */
#include "rtdsp.h"

#include <math.h>
#include <string.h>

#ifndef RT_BREAK
#define RT_BREAK 0
#endif

uint16_t rt_crc16(const uint8_t *data, size_t n) {
    uint16_t crc = 0xFFFF;
    for (size_t i = 0; i < n; i++) {
        crc ^= (uint16_t)data[i] << 8;
        for (int b = 0; b < 8; b++)
            crc = (crc & 0x8000) ? (uint16_t)((crc << 1) ^ 0x1021) : (uint16_t)(crc << 1);
    }
    return crc;
}

size_t rt_cobs_encode(const uint8_t *in, size_t n, uint8_t *out) {
    size_t code_at = 0, o = 1;
    uint8_t code = 1;
    for (size_t i = 0; i < n; i++) {
        if (in[i] == 0) {
            out[code_at] = code;
            code_at = o++;
            code = 1;
        } else {
            out[o++] = in[i];
            if (++code == 0xFF) {
                out[code_at] = code;
                code_at = o++;
                code = 1;
            }
        }
    }
    out[code_at] = code;
    return o;
}

int rt_cobs_decode(const uint8_t *in, size_t n, uint8_t *out, size_t cap) {
    size_t i = 0, o = 0;
    while (i < n) {
        uint8_t code = in[i++];
        if (code == 0 || i + code - 1 > n)
            return -1;
        for (int k = 1; k < code; k++) {
            if (in[i] == 0 || o >= cap)
                return -1;
            out[o++] = in[i++];
        }
        if (code != 0xFF && i < n) {
            if (o >= cap)
                return -1;
            out[o++] = 0;
        }
    }
    return (int)o;
}

size_t rt_serial_frame(uint8_t cmd_id, const uint8_t *payload, size_t len, uint8_t *out) {
    uint8_t raw[1 + RT_MAX_PAYLOAD + 1 + 2];
    raw[0] = cmd_id;
    memcpy(raw + 1, payload, len);
    uint16_t crc = rt_crc16(raw, len + 1);
    raw[len + 1] = (uint8_t)(crc >> 8);
    raw[len + 2] = (uint8_t)(crc & 0xFF);
    size_t n = rt_cobs_encode(raw, len + 3, out);
    out[n] = 0;
    return n + 1;
}

uint16_t rt_can_id(int node_id, uint8_t cmd_id) {
    return (uint16_t)(((unsigned)node_id << RT_NODE_SHIFT) | cmd_id);
}

static uint64_t get_le(const uint8_t *p, size_t n) {
    uint64_t w = 0;
    for (size_t i = 0; i < n; i++)
        w |= (uint64_t)p[i] << (8 * i);
    return w;
}

static void put_le(uint8_t *p, uint64_t w, size_t n) {
    for (size_t i = 0; i < n; i++)
        p[i] = (uint8_t)(w >> (8 * i));
}

void rt_init(rt_device *d, const rt_params *p, rt_send_fn send, void *ctx) {
    memset(d, 0, sizeof *d);
    d->p = *p;
    d->send = send;
    d->ctx = ctx;
    d->state = RT_IDLE;
    d->current_a = p->safe_current_a;
    d->enabled_a = p->safe_current_a;
    d->last_seq = -1;
    d->last_cmd_period = INT64_MIN / 2;
}

void rt_rx_error(rt_device *d) { d->rx_errors++; }

static double param_value(const rt_device *d, unsigned id) {
    const rt_params *p = &d->p;
    switch (id) {
    case 1: return p->resolution_m;
    case 2: return p->watchdog_s;
    case 3: return p->feedback_rate_hz;
    case 4: return p->heartbeat_rate_hz;
    case 5: return p->safe_current_a;
    case 6: return p->rated_current_a;
    case 7: return p->loop_rate_hz;
    case 8: return p->stroke_m;
    case 9: return p->node_id;
    case 10: return p->safe_action;
    case 11: return p->hold_kp_a_per_m;
    case 12: return p->hold_ki_a_per_m_s;
    case 13: return p->hold_limit_a;
    case 14: return p->center_rate_m_s;
    default: return NAN;
    }
}

static void answer_param(rt_device *d, unsigned id) {
    float v = (float)param_value(d, id);
    uint32_t bits;
    if (isnan(v))
        bits = 0x7FC00000u;     /* the canonical NaN the host accepts */
    else
        memcpy(&bits, &v, sizeof bits);
    uint8_t out[6];
    put_le(out, (uint64_t)id | (uint64_t)bits << 16, 6);
    d->send(d->ctx, RT_PARAM_VALUE, out, 6);
}

static void answer_version(rt_device *d) {
    uint64_t uptime_ms = (uint64_t)llround((double)d->period / d->p.loop_rate_hz * 1000.0) % 4294967296ull;
    uint8_t out[8];
    put_le(out, RT_PROTOCOL_VERSION | RT_FW_MAJOR << 8 | RT_FW_MINOR << 16 | (uint64_t)RT_FW_PATCH << 24
           | uptime_ms << 32, 8);
    d->send(d->ctx, RT_FW_VERSION, out, 8);
}

static void enter(rt_device *d, int state) {
    if (d->state == RT_ENABLED && state != RT_ENABLED && RT_BREAK != 8)
        d->has_target = 0;      /* the next safe period holds where the piston then is */
    d->state = state;
}

static void command(rt_device *d, uint8_t seq, int enable, double current_a) {
    if (seq != d->last_seq || RT_BREAK == 3) {
        d->last_seq = seq;
        d->last_cmd_period = d->period;
    }
    d->cmd_seq = seq;
    int next = enable ? RT_ENABLED : RT_IDLE;
    if (d->state == RT_SAFE_FAULT) {
        if (enable && RT_BREAK != 5)
            next = RT_SAFE_FAULT;       /* only an enable edge leaves the latch */
        else if (!enable)
            d->latched = 0;
    }
    enter(d, next);
    if (next != RT_ENABLED) {
        d->live &= (uint8_t)~RT_F_OVERCURRENT;
        d->current_a = d->p.safe_current_a;
        return;
    }
    d->has_target = RT_BREAK == 8 ? d->has_target : 0;
    d->integral_a = 0.0;
    double rated = d->p.rated_current_a;
    if (fabs(current_a) <= rated) {
        d->live &= (uint8_t)~RT_F_OVERCURRENT;
    } else {
        if (RT_BREAK != 6)
            d->live |= RT_F_OVERCURRENT;
        current_a = copysign(rated, current_a);
    }
    d->current_a = current_a;
    d->enabled_a = current_a;
}

/* The host's messages are checked field by field (length, reserved bits); the DSP's own
 * messages, which another board on the link may send, by length only, and ignored. */
void rt_receive(rt_device *d, uint8_t cmd_id, const uint8_t *payload, size_t len) {
    static const uint8_t lengths[8] = {0, 6, 8, 8, 0, 8, 2, 6};
    if (cmd_id == 0 || cmd_id > 7 || len != lengths[cmd_id]) {
        d->rx_errors++;
        return;
    }
    uint64_t w = get_le(payload, len);
    if (cmd_id == RT_COMMAND && ((w >> 9) & 0x7F) != 0) {
        d->rx_errors++;         /* reserved bits set */
        return;
    }
    d->rx_ok++;
    if (cmd_id == RT_COMMAND)
        command(d, (uint8_t)(w & 0xFF), (int)((w >> 8) & 1), (int32_t)(uint32_t)(w >> 16) * 1e-9);
    else if (cmd_id == RT_VERSION_REQUEST)
        answer_version(d);
    else if (cmd_id == RT_PARAM_READ)
        answer_param(d, (unsigned)(w & 0xFFFF));
}

void rt_can_receive(rt_device *d, uint32_t id, int extended, int remote, const uint8_t *data, size_t dlc) {
    if (extended || remote || id > 0x7FF) {
        if ((id >> RT_NODE_SHIFT) == (uint32_t)d->p.node_id)   /* as the Python DSP counts them */
            d->rx_errors++;
        return;
    }
    if ((int)(id >> RT_NODE_SHIFT) != d->p.node_id)
        return;
    rt_receive(d, (uint8_t)(id & 0x1F), data, dlc);
}

static double clamp(double x, double lim) { return x > lim ? lim : (x < -lim ? -lim : x); }

/* In ENABLED: how long the reading has stayed within RT_TAKEOVER_BAND_M of an anchor. */
static void watch_still(rt_device *d, long counts) {
    if (counts == RT_INVALID_COUNTS) {
        d->has_anchor = 0;
        d->still_s = 0.0;
        return;
    }
    if (!d->has_anchor || fabs((double)(counts - d->anchor_counts)) * d->p.resolution_m > RT_TAKEOVER_BAND_M) {
        d->has_anchor = 1;
        d->anchor_counts = counts;
        d->still_s = 0.0;
    } else {
        d->still_s += 1.0 / d->p.loop_rate_hz;
    }
}

/* Outside ENABLED: the safe action's current from the device's own reading. */
static void safe_output(rt_device *d, long counts) {
    const rt_params *p = &d->p;
    double null = p->safe_current_a;
    if (p->safe_action == RT_ZERO_CURRENT || counts == RT_INVALID_COUNTS) {
        d->current_a = null;
        return;
    }
    double T = 1.0 / p->loop_rate_hz, x = counts * p->resolution_m;
    double lim = p->hold_limit_a;
    if (!d->has_target) {
        d->has_target = 1;
        d->target_m = x;
        /* bumpless from the current that held a still piston (a load); a moving one's drove a
         * move or a runaway, and the integral starts empty. 1 / w_h = k_p / (2 k_i). */
        double window_s = p->hold_ki_a_per_m_s > 0.0 ? p->hold_kp_a_per_m / (2.0 * p->hold_ki_a_per_m_s) : 1e300;
        d->integral_a = d->still_s >= window_s ? clamp(d->enabled_a - null, lim) : 0.0;
    }
    if (p->safe_action == RT_CENTER) {
        double step = p->center_rate_m_s * T;
        d->target_m += clamp(0.5 * p->stroke_m - d->target_m, step);
    }
    double e = d->target_m - x;
    d->integral_a = clamp(d->integral_a + p->hold_ki_a_per_m_s * e * T, lim);   /* no wind-up */
    d->current_a = clamp(null + clamp(p->hold_kp_a_per_m * e + d->integral_a, lim), p->rated_current_a);
}

void rt_period(rt_device *d, long counts, int at_end_stop) {
    double watchdog_s = d->p.watchdog_s * (RT_BREAK == 4 ? 2.0 : 1.0);
    double since_s = (double)(d->period - d->last_cmd_period) / d->p.loop_rate_hz;
    if (d->state == RT_ENABLED && since_s > watchdog_s + 1e-9) {
        enter(d, RT_SAFE_FAULT);
        d->latched |= RT_F_WATCHDOG;
        d->live &= (uint8_t)~RT_F_OVERCURRENT;
        d->watchdog_trips++;
    }
    if (at_end_stop)
        d->live |= RT_F_END_STOP;
    else
        d->live &= (uint8_t)~RT_F_END_STOP;
    if (d->state != RT_ENABLED)
        safe_output(d, counts);
    else
        watch_still(d, counts);
}

void rt_send_feedback(rt_device *d, long counts) {
    uint8_t faults = d->latched | d->live;
    if (counts == RT_INVALID_COUNTS)
        faults |= RT_F_SENSOR;
    uint64_t t_raw = (uint64_t)llround((double)d->period / d->p.loop_rate_hz / 10e-6) & 0xFFFF;
    uint8_t out[9] = {0};
    put_le(out, ((uint64_t)counts & 0xFFFFFF) | (uint64_t)d->fb_seq << 24 | (uint64_t)d->cmd_seq << 32
           | (uint64_t)faults << 40 | t_raw << 48, 8);
    d->fb_seq++;
    d->send(d->ctx, RT_FEEDBACK, out, RT_BREAK == 1 ? 9 : 8);
}

void rt_send_heartbeat(rt_device *d) {
    uint64_t lock = d->state != RT_ENABLED && RT_BREAK != 7;
    uint8_t out[8];
    put_le(out, (uint64_t)d->state | lock << 4 | (uint64_t)(d->latched | d->live) << 8
           | (uint64_t)d->rx_ok << 16 | (uint64_t)d->rx_errors << 32 | (uint64_t)d->watchdog_trips << 48, 8);
    d->send(d->ctx, RT_HEARTBEAT, out, 8);
}
