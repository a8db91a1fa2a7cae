/* rtdsp: a C reference of the DSP side of the rtctl wire protocol (docs/protocol.md).
 *
 * The device core has no I/O and no clock of its own: the board's code (or sim_main.c, a
 * simulated board on a pseudo-terminal) passes in the frames it received, the encoder
 * reading and the time in whole loop periods, and sends what the core gives back. Plain
 * C11, no allocation, no floating point beyond float/double arithmetic: it builds for a
 * DSP's bare-metal toolchain as it builds here.
 */
#ifndef RTDSP_H
#define RTDSP_H

#include <stddef.h>
#include <stdint.h>

#define RT_PROTOCOL_VERSION 2
#define RT_FW_MAJOR 0
#define RT_FW_MINOR 1
#define RT_FW_PATCH 0

enum rt_cmd { RT_COMMAND = 0x01, RT_FEEDBACK = 0x02, RT_HEARTBEAT = 0x03, RT_VERSION_REQUEST = 0x04,
              RT_FW_VERSION = 0x05, RT_PARAM_READ = 0x06, RT_PARAM_VALUE = 0x07 };
enum rt_state { RT_IDLE = 0, RT_ENABLED = 1, RT_SAFE_FAULT = 2 };
enum rt_fault { RT_F_WATCHDOG = 1u << 0, RT_F_END_STOP = 1u << 1, RT_F_SENSOR = 1u << 2,
                RT_F_OVERCURRENT = 1u << 3 };
enum rt_action { RT_ZERO_CURRENT = 0, RT_HOLD = 1, RT_CENTER = 2 };

#define RT_NODE_SHIFT 5
#define RT_MAX_PAYLOAD 8
#define RT_MAX_WIRE (1 + 1 + RT_MAX_PAYLOAD + 2 + 1)   /* COBS code + id + payload + CRC + 0x00 */
#define RT_INVALID_COUNTS (-(1L << 23))                /* the reading of an encoder in error */

/* The board's parameters (SI), answered to PARAM_READ by id (docs/protocol.md). */
typedef struct {
    double resolution_m;       /* 1 */
    double watchdog_s;         /* 2 */
    double feedback_rate_hz;   /* 3 */
    double heartbeat_rate_hz;  /* 4 */
    double safe_current_a;     /* 5: i_null, the bias-compensated null */
    double rated_current_a;    /* 6 */
    double loop_rate_hz;       /* 7 */
    double stroke_m;           /* 8 */
    int node_id;               /* 9 */
    int safe_action;           /* 10 */
    double hold_kp_a_per_m;    /* 11 */
    double hold_ki_a_per_m_s;  /* 12 */
    double hold_limit_a;       /* 13 */
    double center_rate_m_s;    /* 14 */
} rt_params;

/* Where the core's frames go: (cmd_id, payload, length). */
typedef void (*rt_send_fn)(void *ctx, uint8_t cmd_id, const uint8_t *payload, size_t len);

typedef struct {
    rt_params p;
    rt_send_fn send;
    void *ctx;
    int state;
    uint8_t latched, live;
    double current_a;          /* what the valve is given this period */
    uint16_t rx_ok, rx_errors, watchdog_trips;
    uint8_t cmd_seq, fb_seq;
    int last_seq;              /* -1: none yet */
    int64_t last_cmd_period;   /* period in which the last *new* COMMAND arrived */
    int64_t period;            /* device time: whole loop periods since power-up */
    int has_target;
    double target_m, integral_a;
    double enabled_a;          /* the last current applied while ENABLED */
    int has_anchor;            /* stillness: a reading, and how long the piston has stayed */
    long anchor_counts;        /* within RT_TAKEOVER_BAND_M of it (the hold takes over a */
    double still_s;            /* still piston's current) */
} rt_device;

/* The hold takes over the last current of a piston that moved less than this within 1 / w_h
 * (docs/protocol.md "Safe action"). */
#define RT_TAKEOVER_BAND_M 1e-3

/* CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF). */
uint16_t rt_crc16(const uint8_t *data, size_t n);
/* COBS: encode n bytes into out (n + 1 + n / 254 bytes); decode into out, -1 if malformed. */
size_t rt_cobs_encode(const uint8_t *in, size_t n, uint8_t *out);
int rt_cobs_decode(const uint8_t *in, size_t n, uint8_t *out, size_t cap);
/* A serial frame: COBS(id | payload | crc) 0x00 into out (RT_MAX_WIRE bytes); its length. */
size_t rt_serial_frame(uint8_t cmd_id, const uint8_t *payload, size_t len, uint8_t *out);

/* CAN: 11-bit id node << 5 | cmd. */
uint16_t rt_can_id(int node_id, uint8_t cmd_id);

void rt_init(rt_device *d, const rt_params *p, rt_send_fn send, void *ctx);
/* One decoded, CRC-checked frame (any node filtering already done); validates its layout. */
void rt_receive(rt_device *d, uint8_t cmd_id, const uint8_t *payload, size_t len);
/* One frame the link rejected (CRC, COBS, length). */
void rt_rx_error(rt_device *d);
/* A CAN frame from the bus: rejects extended/remote frames and bad DLCs of this node. */
void rt_can_receive(rt_device *d, uint32_t id, int extended, int remote, const uint8_t *data, size_t dlc);
/* The start of period `d->period`: watchdog, then the valve current for the period from the
 * reading `counts` (RT_INVALID_COUNTS: the encoder failed). */
void rt_period(rt_device *d, long counts, int at_end_stop);
void rt_send_feedback(rt_device *d, long counts);
void rt_send_heartbeat(rt_device *d);

#endif
