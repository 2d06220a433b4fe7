/* What both foreign reference ECUs (etc_ecu.c, pta_ecu.c) run their logic with: the defects they were
 * built with, and either the SocketCAN program (main) or, with -DCANHIL_CORE, the four functions canhil's
 * virtual time calls (canhil.dut.native, docs/dut.md "C firmware in virtual time"). Included once, at the
 * end of each ECU, after it has defined: struct ecu, ecu_init, ecu_receive, ecu_period, PERIOD_S,
 * ECU_PROGRAM (its name in messages) and ID_SENSOR_IN (the sensor frame it filters for besides
 * Driver_Cmd). No canhil code. */
#ifndef CANHIL_EXAMPLE_HARNESS_H
#define CANHIL_EXAMPLE_HARNESS_H

static const char *defects(void) {
    return ""
#ifdef DEFECT_NO_SAFE_STATE
           ", DEFECT_NO_SAFE_STATE"
#endif
#ifdef DEFECT_BAD_CRC
           ", DEFECT_BAD_CRC"
#endif
#ifdef DEFECT_NO_RECOVERY
           ", DEFECT_NO_RECOVERY"
#endif
#ifdef DEFECT_REPEAT_COUNTER
           ", DEFECT_REPEAT_COUNTER"
#endif
        ;
}

#ifdef CANHIL_CORE
static struct ecu core;

void core_init(void) { crc_init(); ecu_init(&core); }

void core_receive(double t, uint32_t can_id, const uint8_t *data, int dlc) {
    struct can_frame f;
    memset(&f, 0, sizeof f);
    f.can_id = can_id;
    int n = dlc < 0 ? 0 : dlc > 8 ? 8 : dlc;
    memcpy(f.data, data, (size_t)n);
    f.can_dlc = (uint8_t)n; /* a wrong DLC reaches the input's check as it came */
    ecu_receive(&core, t, &f);
}

uint32_t core_period(double t, uint8_t *data) {
    struct can_frame f;
    ecu_period(&core, t, &f);
    memcpy(data, f.data, 8);
    return f.can_id;
}

double core_period_s(void) { return PERIOD_S; }

const char *core_defects(void) { return defects(); }
#else
static volatile sig_atomic_t stop_flag = 0;
static void on_signal(int sig) { (void)sig; stop_flag = 1; }

static double now_s(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + ts.tv_nsec * 1e-9;
}

int main(int argc, char **argv) {
    const char *ifname = "vcan0";
    double scale = 1.0, duration = -1.0;
    for (int i = 1; i < argc; i++) {
        if (!strcmp(argv[i], "--interface") && i + 1 < argc) ifname = argv[++i];
        else if (!strcmp(argv[i], "--time-scale") && i + 1 < argc) scale = atof(argv[++i]);
        else if (!strcmp(argv[i], "--duration") && i + 1 < argc) duration = atof(argv[++i]);
        else { fprintf(stderr, "usage: %s [--interface IF] [--time-scale K] [--duration S]\n", argv[0]); return 2; }
    }
    if (!(scale >= 1.0)) { fprintf(stderr, ECU_PROGRAM ": --time-scale must be >= 1\n"); return 2; }
    crc_init();
    int s = socket(PF_CAN, SOCK_RAW, CAN_RAW);
    if (s < 0) { perror(ECU_PROGRAM ": socket(PF_CAN, SOCK_RAW, CAN_RAW)"); return 1; }
    struct ifreq ifr;
    memset(&ifr, 0, sizeof ifr);
    strncpy(ifr.ifr_name, ifname, IFNAMSIZ - 1);
    if (ioctl(s, SIOCGIFINDEX, &ifr) < 0) { perror(ECU_PROGRAM ": SIOCGIFINDEX"); return 1; }
    struct sockaddr_can addr;
    memset(&addr, 0, sizeof addr);
    addr.can_family = AF_CAN;
    addr.can_ifindex = ifr.ifr_ifindex;
    if (bind(s, (struct sockaddr *)&addr, sizeof addr) < 0) { perror(ECU_PROGRAM ": bind"); return 1; }
    struct can_filter filters[2] = {{ID_SENSOR_IN, CAN_SFF_MASK | CAN_EFF_FLAG | CAN_RTR_FLAG},
                                    {ID_DRIVER_CMD, CAN_SFF_MASK | CAN_EFF_FLAG | CAN_RTR_FLAG}};
    setsockopt(s, SOL_CAN_RAW, CAN_RAW_FILTER, filters, sizeof filters);
    signal(SIGINT, on_signal);
    signal(SIGTERM, on_signal);

    struct ecu ecu;
    ecu_init(&ecu);
    fprintf(stderr, ECU_PROGRAM ": on %s, time scale %g%s\n", ifname, scale, defects());
    double t0 = now_s(), due = 0.0;
    while (!stop_flag && (duration < 0 || due < duration)) {
        double t = (now_s() - t0) / scale;
        if (t >= due) {
            struct can_frame f;
            ecu_period(&ecu, t, &f);
            if (write(s, &f, sizeof f) != (ssize_t)sizeof f && errno != ENOBUFS) perror(ECU_PROGRAM ": write");
            due += PERIOD_S;
            if (due < t) due = t + PERIOD_S; /* far behind: skip, do not burst */
            continue;
        }
        double wait = (due - t) * scale;
        struct timespec ts = {(time_t)wait, (long)((wait - (double)(time_t)wait) * 1e9)};
        struct pollfd pfd = {s, POLLIN, 0};
        int n = ppoll(&pfd, 1, &ts, NULL);
        if (n > 0 && (pfd.revents & POLLIN)) {
            struct can_frame f;
            while (recv(s, &f, sizeof f, MSG_DONTWAIT) == (ssize_t)sizeof f) ecu_receive(&ecu, (now_s() - t0) / scale, &f);
        }
    }
    close(s);
    return 0;
}
#endif

#endif
