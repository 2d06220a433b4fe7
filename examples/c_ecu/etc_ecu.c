/*
 * A foreign electronic-throttle ECU in C on raw SocketCAN: no canhil code, only the bus contract
 * (`canhil contract ecu`, docs/dut.md) written out by hand from dbc/canhil.dbc.
 *
 * Every 1 ms it sends ETC_Cmd (0x080, MotorVoltage s16 x 0.001 V in bytes 2..3) with its own alive
 * counter (byte 1, bits 0..3) and CRC-8 SAE J1850 in byte 0 over the E2E data id (low, high byte)
 * and bytes 1..7. It reads ETC_Sensor (0x100, 1 ms) and Driver_Cmd (0x200, 10 ms) and checks each
 * (DLC 8, CRC, repeated counter, timeout after 3 cycles, valid again after 2 good frames). With both
 * valid it runs the throttle position controller (the same law as examples/py_ecu/etc_ecu.py: a
 * speed profile towards the setpoint, a speed loop on an alpha-beta estimate, spring, preload and
 * friction feed-forward, an integrator, a frozen command while the plate holds at the setpoint);
 * otherwise it sends the safe command 0 V.
 *
 *   cc -O2 -o etc_ecu etc_ecu.c -lm
 *   ./etc_ecu [--interface vcan0] [--time-scale K] [--duration S]
 *
 * --time-scale K: every period and timeout K times longer on the wall clock (the bench's slow motion).
 * Defects for the tests (compile-time): -DDEFECT_NO_SAFE_STATE (keep the last command when the inputs
 * are lost), -DDEFECT_BAD_CRC (a wrong CRC in every frame), -DDEFECT_NO_RECOVERY (stay at 0 V after
 * the first timeout), -DDEFECT_REPEAT_COUNTER (the alive counter never moves).
 */
#define _GNU_SOURCE
#include <errno.h>
#include <linux/can.h>
#include <linux/can/raw.h>
#include <math.h>
#include <net/if.h>
#include <poll.h>
#include <signal.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/ioctl.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

#include "e2e.h"

#define ID_ETC_CMD 0x080u
#define ID_ETC_SENSOR 0x100u
#define ID_DRIVER_CMD 0x200u
#define DATA_ID_ETC_CMD 4224u
#define DATA_ID_ETC_SENSOR 4352u
#define DATA_ID_DRIVER_CMD 4608u
#define PERIOD_S 0.001

/* Controller (the values of examples/py_ecu/etc_ecu.py's Controller defaults). */
#define KV 0.0367
#define BRAKE_DEG_S2 27733.0
#define K_LIN 89.88
#define KI 326.0
#define DEADBAND_DEG 0.05
#define MAX_SPEED 1500.0
#define HOLD_BAND_DEG 0.082
#define HOLD_SPEED 30.0
#define BETA 0.3724
#define FRICTION 2.475
#define SPRING_V_PER_DEG 0.0060
#define PRELOAD_V 1.55
#define FRICTION_V 1.1
#define LIMP_HOME_DEG 11.0



static uint16_t u16(const uint8_t *d, int byte) { return (uint16_t)(d[byte] | (d[byte + 1] << 8)); }

struct controller { int started, holding; double x, v, integral, u; };

static double clamp(double x, double lo, double hi) { return x < lo ? lo : x > hi ? hi : x; }

static double control_step(struct controller *c, double angle, double setpoint) {
    if (!c->started) { c->started = 1; c->x = angle; c->v = 0.0; }
    double pred = c->x + c->v * PERIOD_S;
    double r = angle - pred;
    c->x = pred + 0.5 * r;
    c->v += BETA * r / PERIOD_S;
    double e = setpoint - c->x;
    if (c->holding) {
        if (fabs(e) < 2.0 * HOLD_BAND_DEG) return c->u;
        c->holding = 0;
    } else if (fabs(e) < HOLD_BAND_DEG && fabs(c->v) < HOLD_SPEED) {
        c->holding = 1;
        return c->u;
    }
    double vd;
    double prof = sqrt(2.0 * BRAKE_DEG_S2 * fabs(e));
    if (fabs(e) * K_LIN < prof) vd = K_LIN * e;
    else vd = copysign(fmin(MAX_SPEED, prof), e);
    double off = setpoint - LIMP_HOME_DEG;
    double hold = SPRING_V_PER_DEG * off + (fabs(off) > 0.2 ? copysign(PRELOAD_V, off) : 0.0);
    if (fabs(e) > DEADBAND_DEG) c->integral = clamp(c->integral + KI * e * PERIOD_S, -4.0, 4.0);
    double friction = fabs(vd) > 20.0 ? copysign(FRICTION * FRICTION_V, vd) : 0.0;
    c->u = clamp(hold + KV * (vd - c->v) + friction + c->integral, -12.0, 12.0);
    return c->u;
}

/* The ECU: its inputs, the law and the command of one period. harness.h (included at the end) drives it
 * from a raw SocketCAN socket and the monotonic clock; built with -DCANHIL_CORE (and -shared -fPIC) the same
 * code is a shared library with four functions (core_init, core_receive, core_period, core_period_s) that
 * canhil runs in virtual time (canhil.dut.native, docs/dut.md: "C firmware in virtual time"). */
struct ecu {
    struct input sensor, driver;
    struct controller ctl;
    int closed_loop, timed_out_once, counter;
    double u;
};

static void ecu_init(struct ecu *e) {
    memset(e, 0, sizeof *e);
    struct input sensor = {DATA_ID_ETC_SENSOR, 3 * 0.001, 0, 0.0, -1, 0, {0}};
    struct input driver = {DATA_ID_DRIVER_CMD, 3 * 0.010, 0, 0.0, -1, 0, {0}};
    e->sensor = sensor;
    e->driver = driver;
}

static void ecu_receive(struct ecu *e, double t, const struct can_frame *f) {
    if ((f->can_id & CAN_SFF_MASK) == ID_ETC_SENSOR) input_receive(&e->sensor, t, f);
    else if ((f->can_id & CAN_SFF_MASK) == ID_DRIVER_CMD) input_receive(&e->driver, t, f);
}

/* One period at ECU time t (s): the motor voltage, in the ETC_Cmd frame written to *f. */
static void ecu_period(struct ecu *e, double t, struct can_frame *f) {
    int ok = input_valid(&e->sensor, t) && input_valid(&e->driver, t);
#ifdef DEFECT_NO_RECOVERY
    if (e->timed_out_once) ok = 0;
#endif
    if (ok) {
        if (!e->closed_loop) { memset(&e->ctl, 0, sizeof e->ctl); e->closed_loop = 1; }
        double tps1 = u16(e->sensor.data, 2) * 0.01;
        double tps2 = (4.5 - u16(e->sensor.data, 4) * 0.001) / 0.04;
        double setpoint = u16(e->driver.data, 2) * 0.01;
        e->u = control_step(&e->ctl, 0.5 * (tps1 + tps2), setpoint);
    } else {
        if (e->closed_loop) e->timed_out_once = 1;
        e->closed_loop = 0;
#ifndef DEFECT_NO_SAFE_STATE
        e->u = 0.0;
#endif
    }
    memset(f, 0, sizeof *f);
    f->can_id = ID_ETC_CMD;
    f->can_dlc = 8;
    long raw = lround(e->u * 1000.0);
    int16_t mv = (int16_t)(raw > 32767 ? 32767 : raw < -32768 ? -32768 : raw);
    f->data[1] = (uint8_t)(e->counter & 0x0F);
    f->data[2] = (uint8_t)((uint16_t)mv & 0xFF);
    f->data[3] = (uint8_t)((uint16_t)mv >> 8);
    f->data[0] = e2e_crc(DATA_ID_ETC_CMD, f->data);
#ifdef DEFECT_BAD_CRC
    f->data[0] ^= 0x5A;
#endif
#ifndef DEFECT_REPEAT_COUNTER
    e->counter = (e->counter + 1) & 0x0F;
#endif
}

#define ECU_PROGRAM "etc_ecu"
#define ID_SENSOR_IN ID_ETC_SENSOR
#include "harness.h"
