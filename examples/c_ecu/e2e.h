/* The receive side of the canhil E2E profile for the foreign reference ECUs (etc_ecu.c, pta_ecu.c):
 * the CRC-8 SAE J1850 table and check, and one input's monitor (a wrong DLC or CRC or a repeated
 * counter rejects the frame; valid after 2 good frames, invalid after its timeout). No canhil code:
 * written from `canhil contract ecu` (docs/dut.md). Included once by each ECU, so the functions
 * are static. */
#ifndef CANHIL_EXAMPLE_E2E_H
#define CANHIL_EXAMPLE_E2E_H

#include <linux/can.h>
#include <stdint.h>
#include <string.h>

static uint8_t crc_table[256];

static void crc_init(void) {
    for (int b = 0; b < 256; b++) {
        uint8_t crc = (uint8_t)b;
        for (int k = 0; k < 8; k++) crc = (crc & 0x80) ? (uint8_t)((crc << 1) ^ 0x1D) : (uint8_t)(crc << 1);
        crc_table[b] = crc;
    }
}

/* CRC-8 SAE J1850 (poly 0x1D, init 0xFF, final xor 0xFF) over the data id and bytes 1..7. */
static uint8_t e2e_crc(uint16_t data_id, const uint8_t *data) {
    uint8_t crc = 0xFF;
    crc = crc_table[crc ^ (data_id & 0xFF)];
    crc = crc_table[crc ^ (data_id >> 8)];
    for (int i = 1; i < 8; i++) crc = crc_table[crc ^ data[i]];
    return crc ^ 0xFF;
}

struct input {
    uint16_t data_id;
    double timeout_s;
    int have;         /* a good frame seen */
    double last_good; /* ECU time of the last good frame */
    int counter;      /* -1: none yet */
    int streak;       /* good frames since the last bad one or timeout */
    uint8_t data[8];
};

static void input_receive(struct input *in, double t, const struct can_frame *f) {
    if (in->have && t - in->last_good > in->timeout_s) in->streak = 0;
    if (f->can_dlc != 8 || f->data[0] != e2e_crc(in->data_id, f->data)) { in->streak = 0; return; }
    int counter = f->data[1] & 0x0F;
    if (counter == in->counter) { in->streak = 0; return; }
    in->counter = counter;
    in->streak++;
    in->have = 1;
    in->last_good = t;
    memcpy(in->data, f->data, 8);
}

static int input_valid(const struct input *in, double t) {
    return in->have && t - in->last_good <= in->timeout_s && in->streak >= 2;
}

#endif
