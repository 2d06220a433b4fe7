/*
 * A foreign electronic-throttle ECU in C on raw SocketCAN: no canhil code, only the bus contract
 * (`canhil contract ecu`, docs/dut.md) written out by hand from dbc/canhil.dbc.
 *
 * Every 1 ms it sends ETC_Cmd (0x080, MotorVoltage s16 x 0.001 V in bytes 2..3) with its own alive
 * counter (byte 1, bits 0..3) and CRC-8 SAE J1850 in byte 0 over the E2E data id (low, high byte)
 * and bytes 1..7. It reads ETC_Sensor (0x100, 1 ms) and Driver_Cmd (0x200, 10 ms) and checks each
 * (DLC 8, CRC, repeated counter, timeout after 3 cycles, valid again after 2 good frames). With both
 * valid it runs the throttle position controller (the same law as examples/py_ecu/etc_ecu.py: an
 * observer on the nominal plate with the measured current as its input, a speed profile towards the
 * setpoint, a speed loop, spring, preload and friction feed-forward, an integrator, and a hold decided
 * on sample means; control_step below); otherwise it sends the safe command 0 V.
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

/* Controller: the values of examples/py_ecu/etc_ecu.py's Controller defaults. Each can be set with -DNAME=VALUE
 * (tools/tune_c_etc_ecu.py searches them; docs/dut.md says how they were chosen). */
#ifndef KV
#define KV 0.0357 /* V per deg/s of speed error */
#endif
#ifndef BRAKE_DEG_S2
#define BRAKE_DEG_S2 27733.0 /* deceleration of the speed profile */
#endif
#ifndef K_LIN
#define K_LIN 129.19 /* 1/s: the profile's linear part near the setpoint */
#endif
#ifndef KI
#define KI 315.1 /* V/(deg s) */
#endif
#ifndef DEADBAND_DEG
#define DEADBAND_DEG 0.0653 /* the integrator stops inside it */
#endif
#ifndef MAX_SPEED
#define MAX_SPEED 1500.0 /* deg/s */
#endif
#ifndef HOLD_BAND_DEG
#define HOLD_BAND_DEG 0.0595 /* a plate at rest this close to the setpoint is held */
#endif
#ifndef HOLD_SPEED
#define HOLD_SPEED 32.5 /* deg/s: and its speed estimate below this */
#endif
#ifndef FRICTION
#define FRICTION 1.820 /* Coulomb feed-forward, in units of FRICTION_V */
#endif
#ifndef RELEASE_DEG
#define RELEASE_DEG 0.1252 /* a hold whose mean error exceeds this is released */
#endif
#ifndef REST_BAND_DEG
#define REST_BAND_DEG 0.0698 /* largest move of a WINDOW mean over WINDOW samples of a plate at rest */
#endif
#ifndef KO_X
#define KO_X 0.4922 /* observer gains */
#endif
#ifndef KO_V
#define KO_V 149.43
#endif
#ifndef KO_D
#define KO_D 27457.0
#endif
#define WINDOW 8
#define RING (2 * WINDOW)

/* The nominal throttle body, as holding voltages and as accelerations of the plate (deg/s^2): the return
 * spring and the limp-home preload, Coulomb friction, per ampere of motor current, viscous friction. */
#define SPRING_V_PER_DEG 0.0060
#define PRELOAD_V 1.55
#define FRICTION_V 1.1
#define LIMP_HOME_DEG 11.0
#define ACCEL_PER_A 10450.0
#define SPRING_PER_S2 41.4
#define PRELOAD_DEG_S2 10800.0
#define COULOMB_DEG_S2 7750.0
#define VISCOUS_PER_S 4.19

static uint16_t u16(const uint8_t *d, int byte) { return (uint16_t)(d[byte] | (d[byte + 1] << 8)); }

struct controller {
    int started, holding, last_counter, n, rest_count, hold_n;
    double x, v, d, integral, u, current, setpoint, hold_sum;
    double ring[RING]; /* the last RING samples, the newest at (n - 1) % RING */
};

static double clamp(double x, double lo, double hi) { return x < lo ? lo : x > hi ? hi : x; }

/* Mean of the WINDOW samples that end `back` samples before the newest. */
static double window_mean(const struct controller *c, int back) {
    double sum = 0.0;
    for (int k = 0; k < WINDOW; k++) sum += c->ring[(c->n - 1 - back - k + 2 * RING) % RING];
    return sum / WINDOW;
}

/* The nominal spring and preload voltage that holds the plate at `setpoint`: the middle of its static band. */
static double hold_voltage(double setpoint) {
    double off = setpoint - LIMP_HOME_DEG;
    return SPRING_V_PER_DEG * off + (fabs(off) > 0.2 ? copysign(PRELOAD_V, off) : 0.0);
}

/* The plate's acceleration (deg/s^2) that the nominal model expects at angle x, speed v and mean current i (A),
 * plus the estimated unknown part d; a plate at rest stays at rest while the force is inside the Coulomb band. */
static double model_accel(double x, double v, double i, double d) {
    double dev = x - LIMP_HOME_DEG;
    double preload = fabs(dev) > 0.05 ? copysign(PRELOAD_DEG_S2, dev) : PRELOAD_DEG_S2 * dev / 0.05;
    double drive = ACCEL_PER_A * i - SPRING_PER_S2 * dev - preload - VISCOUS_PER_S * v + d;
    if (fabs(v) < 3.0) {
        if (fabs(drive) < COULOMB_DEG_S2) return -v / PERIOD_S; /* stuck */
        return drive - copysign(COULOMB_DEG_S2, drive);
    }
    return drive - copysign(COULOMB_DEG_S2, v);
}

/* One period of the law: the plate angle (deg), the motor current (A) and the setpoint (deg) -> the motor voltage.
 *
 * samples: the sensor samples that are new since the last period, from the sensor frame's alive counter (0 when
 * this period's frame is still queued on the bus, 2 when it came just after the last period). The observer (the
 * angle, the speed and an unknown constant acceleration d, on the nominal model with the measured current as its
 * input: a steady-state Kalman filter for 0.053 deg of sensor noise) advances one period per sample, on its own
 * prediction over a sample it did not see: a sample seen twice is not a plate that stood still.
 *
 * The approach: a speed profile towards the setpoint (the braking distance at BRAKE_DEG_S2, linear near it), a
 * speed loop on the observer's speed, spring, preload and Coulomb friction fed forward, an integrator.
 *
 * Near the setpoint the plate sticks, and what decides there is taken on sample means, not on single noisy
 * samples: a hold begins once the plate has been at rest (the mean of the last WINDOW samples moved less than
 * REST_BAND_DEG from the mean of the WINDOW before) for WINDOW samples in a row within HOLD_BAND_DEG of the
 * setpoint. Held, the command is the nominal spring and preload voltage, the middle of the static band, so no
 * sensor noise reaches the motor (the last command of the approach may lie near the band's edge and creep). The
 * hold's own mean error releases it: beyond 0.2 deg after WINDOW samples, beyond RELEASE_DEG after 3 WINDOW. */
static double control_step(struct controller *c, double angle, double current, double setpoint, int samples) {
    if (!c->started) {
        c->started = 1; c->x = angle; c->v = 0.0; c->d = 0.0; c->current = current; c->setpoint = setpoint;
        for (int k = 0; k < RING; k++) c->ring[k] = angle;
        samples = 0;
    }
    for (int k = 0; k < samples; k++) {
        double a = model_accel(c->x, c->v, 0.5 * (c->current + current), c->d);
        double xp = c->x + c->v * PERIOD_S + 0.5 * a * PERIOD_S * PERIOD_S;
        double vp = c->v + a * PERIOD_S;
        if (k < samples - 1) { c->x = xp; c->v = vp; continue; } /* a sample it did not see */
        double r = angle - xp;
        c->x = xp + KO_X * r;
        c->v = vp + KO_V * r;
        c->d = clamp(c->d + KO_D * r, -30000.0, 30000.0);
    }
    if (samples > 0) {
        c->current = current;
        for (int k = 0; k < samples; k++) c->ring[c->n++ % RING] = angle;
        c->rest_count = fabs(window_mean(c, 0) - window_mean(c, WINDOW)) < REST_BAND_DEG ? c->rest_count + 1 : 0;
        if (c->holding) { c->hold_sum += angle; c->hold_n++; }
    }
    if (setpoint != c->setpoint) { c->setpoint = setpoint; c->holding = 0; c->rest_count = 0; }
    double e = setpoint - c->x;
    if (c->holding) {
        double eh = setpoint - c->hold_sum / (c->hold_n > 0 ? c->hold_n : 1);
        if (!((c->hold_n >= WINDOW && fabs(eh) > 0.2) || (c->hold_n >= 3 * WINDOW && fabs(eh) > RELEASE_DEG)
              || fabs(e) > 1.0)) return c->u;
        c->holding = 0; c->rest_count = 0;
    } else if (c->rest_count >= WINDOW && fabs(setpoint - window_mean(c, 0)) < HOLD_BAND_DEG
               && fabs(c->v) < HOLD_SPEED) {
        c->holding = 1; c->hold_sum = 0.0; c->hold_n = 0; c->integral = 0.0;
        c->u = hold_voltage(setpoint);
        return c->u;
    }
    double vd;
    double prof = sqrt(2.0 * BRAKE_DEG_S2 * fabs(e));
    if (fabs(e) * K_LIN < prof) vd = K_LIN * e;
    else vd = copysign(fmin(MAX_SPEED, prof), e);
    if (fabs(e) > DEADBAND_DEG) c->integral = clamp(c->integral + KI * e * PERIOD_S, -4.0, 4.0);
    double friction = fabs(vd) > 20.0 ? copysign(FRICTION * FRICTION_V, vd) : 0.0;
    c->u = clamp(hold_voltage(setpoint) + KV * (vd - c->v) + friction + c->integral, -12.0, 12.0);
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
        double current = (int16_t)u16(e->sensor.data, 6) * 0.001;
        int samples = e->ctl.started ? (e->sensor.counter - e->ctl.last_counter) & 0x0F : 1;
        e->ctl.last_counter = e->sensor.counter;
        e->u = control_step(&e->ctl, 0.5 * (tps1 + tps2), current, setpoint, samples);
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
