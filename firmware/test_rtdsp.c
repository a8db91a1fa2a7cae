/* Unit checks of the rtdsp core, built and run by tests/test_firmware.py: the CAN frame
 * checks, the layout checks of rt_receive, the state machine and the watchdog, the clamp and
 * the hold. Prints one line per failed check and exits 1 if any failed. */
#include "rtdsp.h"

#include <math.h>
#include <stdio.h>
#include <string.h>

static int failures;
static int sent_id, sent_len;

#define CHECK(cond) do { if (!(cond)) { printf("FAIL %s:%d: %s\n", __FILE__, __LINE__, #cond); failures++; } } while (0)

static void capture(void *ctx, uint8_t cmd_id, const uint8_t *payload, size_t len) {
    (void)ctx, (void)payload;
    sent_id = cmd_id;
    sent_len = (int)len;
}

static void command(rt_device *d, uint8_t seq, int enable, double current_a) {
    int32_t raw = (int32_t)lround(current_a / 1e-9);
    uint8_t p[6] = {seq, (uint8_t)enable};
    memcpy(p + 2, &raw, 4);                      /* little-endian host */
    rt_receive(d, RT_COMMAND, p, 6);
}

int main(void) {
    rt_params p = {1e-5, 0.1, 1000, 10, 0.0, 0.02, 1000, 0.075, 1, RT_HOLD, 2.5, 12.7, 0.005, 0.01};
    rt_device d;
    rt_init(&d, &p, capture, NULL);
    uint8_t six[6] = {0};
    /* CAN: another node ignored; extended, remote and a wrong DLC of this node counted */
    rt_can_receive(&d, rt_can_id(2, RT_COMMAND), 0, 0, six, 6);
    CHECK(d.rx_errors == 0 && d.rx_ok == 0);
    rt_can_receive(&d, rt_can_id(1, RT_COMMAND), 1, 0, six, 6);
    rt_can_receive(&d, rt_can_id(1, RT_COMMAND), 0, 1, six, 6);
    rt_can_receive(&d, rt_can_id(1, RT_COMMAND), 0, 0, six, 5);
    CHECK(d.rx_errors == 3);
    uint8_t req[2] = {9, 0};
    rt_can_receive(&d, rt_can_id(1, RT_PARAM_READ), 0, 0, req, 2);
    CHECK(d.rx_ok == 1 && sent_id == RT_PARAM_VALUE && sent_len == 6);
    /* reserved bits of COMMAND */
    uint8_t bad[6] = {1, 0x02, 0, 0, 0, 0};
    rt_receive(&d, RT_COMMAND, bad, 6);
    CHECK(d.rx_errors == 4 && d.state == RT_IDLE);
    /* enable, the clamp, the watchdog (a repeated seq does not feed it), the latch */
    command(&d, 1, 1, 0.03);
    CHECK(d.state == RT_ENABLED && d.current_a == 0.02 && (d.live & RT_F_OVERCURRENT));
    command(&d, 2, 1, 0.001);
    CHECK(!(d.live & RT_F_OVERCURRENT) && fabs(d.current_a - 0.001) < 1e-12);
    for (int k = 0; k < 150; k++) {
        d.period++;
        command(&d, 2, 1, 0.001);           /* the same seq: no sign of a live host */
        rt_period(&d, 3750, 0);
    }
    CHECK(d.state == RT_SAFE_FAULT && (d.latched & RT_F_WATCHDOG) && d.watchdog_trips == 1);
    /* the piston was still for the 100 ms before the trip (>= 1 / w_h = k_p / (2 k_i) = 98 ms):
     * the hold took over the 1 mA that held it */
    CHECK(fabs(d.integral_a - 0.001) < 1e-9);
    command(&d, 3, 1, 0.0);
    CHECK(d.state == RT_SAFE_FAULT);        /* only an enable edge leaves it */
    command(&d, 4, 0, 0.0);
    CHECK(d.state == RT_IDLE && d.latched == 0);
    /* the hold: the target is the first reading in the safe state; a drift is pushed back */
    rt_period(&d, 3750, 0);
    rt_period(&d, 3760, 0);                  /* 0.1 mm beyond: less than the current taken over */
    CHECK(d.has_target && fabs(d.target_m - 0.0375) < 1e-9 && d.current_a < 0.001 - 2e-4);
    rt_period(&d, 2000, 0);                  /* far off: the clamp */
    CHECK(d.current_a <= p.safe_current_a + p.hold_limit_a + 1e-12);
    if (failures == 0)
        printf("ok\n");
    return failures ? 1 : 0;
}
