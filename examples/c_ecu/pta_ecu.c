/*
 * A foreign pneumatic-throttle (PTA) ECU in C on raw SocketCAN: no canhil code, only the bus contract
 * (`canhil contract ecu --loop pta`, docs/dut.md) written out by hand from dbc/canhil.dbc.
 *
 * Every 10 ms it sends PTA_ValveCmd (0x090, Valve u2 in byte 2 bits 0..1: 0 HOLD, 1 VACUUM, 2 VENT)
 * with its own alive counter (byte 1, bits 0..3) and CRC-8 SAE J1850 in byte 0 over the E2E data id
 * (low, high byte) and bytes 1..7. It reads PTA_Sensor (0x110, ThrottleAngle u16 x 0.01 deg in bytes
 * 2..3) and Driver_Cmd (0x200, ThrottleSetpoint u16 x 0.01 deg in bytes 2..3), both every 10 ms, and
 * checks each (DLC 8, CRC, repeated counter, timeout after 3 cycles, valid again after 2 good frames).
 * With both valid it picks the valve state by a one-step prediction of the rest angle: for each of
 * HOLD, VACUUM and VENT it predicts angle and rate one period ahead on the nominal second-order models
 * (VACUUM towards 85 deg, wn 10 rad/s, zeta 0.8; VENT towards 7 deg, wn 14, zeta 1; HOLD the unforced
 * vacuum model) and the angle where HOLD would then stop the plate (angle + rate / (2 zeta wn)), and
 * takes the state whose rest angle is nearest the setpoint, opening a valve only when it lands
 * HOLD_PREFERENCE_DEG nearer than HOLD. The rate comes from an alpha-beta filter on the angle.
 * Otherwise (an input invalid) it sends the safe command VENT.
 *
 *   cc -O2 -o pta_ecu pta_ecu.c -lm
 *   ./pta_ecu [--interface vcan0] [--time-scale K] [--duration S]
 *
 * --time-scale K: every period and timeout K times longer on the wall clock (the bench's slow motion).
 * Defects for the tests (compile-time): -DDEFECT_NO_SAFE_STATE (HOLD instead of VENT when the inputs
 * are lost: the throttle stays where it was; keeping the last state would be VENT by chance whenever
 * the law was venting at that instant), -DDEFECT_BAD_CRC (a wrong CRC in every frame), -DDEFECT_NO_RECOVERY (stay at VENT
 * after the first timeout), -DDEFECT_REPEAT_COUNTER (the alive counter never moves).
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

#define ID_PTA_VALVE_CMD 0x090u
#define ID_PTA_SENSOR 0x110u
#define ID_DRIVER_CMD 0x200u
#define DATA_ID_PTA_VALVE_CMD 4240u
#define DATA_ID_PTA_SENSOR 4368u
#define DATA_ID_DRIVER_CMD 4608u
#define PERIOD_S 0.010

#define HOLD 0
#define VACUUM 1
#define VENT 2

/* The nominal models of the actuator (the paper's Sec. 5 values, as docs/plants.md states them). */
#define VACUUM_WN 10.0
#define VACUUM_ZETA 0.8
#define VACUUM_TARGET_DEG 85.0
#define VENT_WN 14.0
#define VENT_ZETA 1.0
#define VENT_TARGET_DEG 7.0
#define HOLD_DAMPING (2.0 * VACUUM_ZETA * VACUUM_WN)
/* Tuning (each may be set with -D at build time, e.g. to search gains in virtual time: docs/dut.md). */
#ifndef ALPHA
#define ALPHA 0.5
#endif
#ifndef BETA
#define BETA 0.15
#endif
#ifndef HOLD_PREFERENCE_DEG
#define HOLD_PREFERENCE_DEG 0.3
#endif

static uint16_t u16(const uint8_t *d, int byte) { return (uint16_t)(d[byte] | (d[byte + 1] << 8)); }

struct controller { int started; double x, v; };

static double acceleration(int valve, double x, double v) {
    if (valve == VACUUM) return -2.0 * VACUUM_ZETA * VACUUM_WN * v + VACUUM_WN * VACUUM_WN * (VACUUM_TARGET_DEG - x);
    if (valve == VENT) return -2.0 * VENT_ZETA * VENT_WN * v + VENT_WN * VENT_WN * (VENT_TARGET_DEG - x);
    return -HOLD_DAMPING * v;
}

static int control_step(struct controller *c, double angle, double setpoint) {
    if (!c->started) { c->started = 1; c->x = angle; c->v = 0.0; }
    double pred = c->x + c->v * PERIOD_S;
    double r = angle - pred;
    c->x = pred + ALPHA * r;
    c->v += BETA * r / PERIOD_S;
    int best = HOLD;
    double best_cost = INFINITY;
    for (int valve = HOLD; valve <= VENT; valve++) {
        double v1 = c->v + acceleration(valve, c->x, c->v) * PERIOD_S;
        double x1 = c->x + 0.5 * (c->v + v1) * PERIOD_S;
        double rest = x1 + v1 / HOLD_DAMPING;
        double cost = fabs(rest - setpoint) + (valve == HOLD ? 0.0 : HOLD_PREFERENCE_DEG);
        if (cost < best_cost) { best_cost = cost; best = valve; }
    }
    return best;
}

/* The ECU: its inputs, the law and the command of one period. harness.h (included at the end) drives it
 * from a raw SocketCAN socket and the monotonic clock; built with -DCANHIL_CORE (and -shared -fPIC) the same
 * code is a shared library with four functions (core_init, core_receive, core_period, core_period_s) that
 * canhil runs in virtual time (canhil.dut.native, docs/dut.md: "C firmware in virtual time"). */
struct ecu {
    struct input sensor, driver;
    struct controller ctl;
    int closed_loop, timed_out_once, counter, valve;
};

static void ecu_init(struct ecu *e) {
    memset(e, 0, sizeof *e);
    struct input sensor = {DATA_ID_PTA_SENSOR, 3 * PERIOD_S, 0, 0.0, -1, 0, {0}};
    struct input driver = {DATA_ID_DRIVER_CMD, 3 * PERIOD_S, 0, 0.0, -1, 0, {0}};
    e->sensor = sensor;
    e->driver = driver;
    e->valve = VENT;
}

static void ecu_receive(struct ecu *e, double t, const struct can_frame *f) {
    if ((f->can_id & CAN_SFF_MASK) == ID_PTA_SENSOR) input_receive(&e->sensor, t, f);
    else if ((f->can_id & CAN_SFF_MASK) == ID_DRIVER_CMD) input_receive(&e->driver, t, f);
}

/* One period at ECU time t (s): the valve state, in the PTA_ValveCmd frame written to *f. */
static void ecu_period(struct ecu *e, double t, struct can_frame *f) {
    int ok = input_valid(&e->sensor, t) && input_valid(&e->driver, t);
#ifdef DEFECT_NO_RECOVERY
    if (e->timed_out_once) ok = 0;
#endif
    if (ok) {
        if (!e->closed_loop) { memset(&e->ctl, 0, sizeof e->ctl); e->closed_loop = 1; }
        e->valve = control_step(&e->ctl, u16(e->sensor.data, 2) * 0.01, u16(e->driver.data, 2) * 0.01);
    } else {
        if (e->closed_loop) e->timed_out_once = 1;
        e->closed_loop = 0;
#ifdef DEFECT_NO_SAFE_STATE
        e->valve = HOLD;
#else
        e->valve = VENT;
#endif
    }
    memset(f, 0, sizeof *f);
    f->can_id = ID_PTA_VALVE_CMD;
    f->can_dlc = 8;
    f->data[1] = (uint8_t)(e->counter & 0x0F);
    f->data[2] = (uint8_t)(e->valve & 0x03);
    f->data[0] = e2e_crc(DATA_ID_PTA_VALVE_CMD, f->data);
#ifdef DEFECT_BAD_CRC
    f->data[0] ^= 0x5A;
#endif
#ifndef DEFECT_REPEAT_COUNTER
    e->counter = (e->counter + 1) & 0x0F;
#endif
}

#define ECU_PROGRAM "pta_ecu"
#define ID_SENSOR_IN ID_PTA_SENSOR
#include "harness.h"
