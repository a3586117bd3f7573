/* c_tcm.c - a reference TCM for the DCT HIL emulator: C99, Linux SocketCAN, no other dependency.
 *
 *   ./c_tcm vcan0
 *
 * Speaks dbc/dct_hscan.dbc: reads the plant's frames (ECM_EngineData, ABS_VehicleData, GSM_Lever,
 * HIL_ShaftSpeeds, HIL_ActuatorFeedback) and checks their CRC-8 and alive counter; sends
 * TCM_ClutchCmd, TCM_TorqueRequest and TCM_Status every 10 ms cycle. It launches on C1 in 1st under
 * engine-speed control, shifts up 1-2-3-4-5-6 by a vehicle-speed schedule with a clutch crossover,
 * and opens both clutches (LimpHome = 1) when a frame it needs is lost.
 * Time: its own 10 ms timer (timerfd) until it hears HIL_SimClock with SimClockMode = 1; from then
 * on one cycle per new SimTick, followed by TCM_SimAck (virtual time, see the DBC's comments).
 * In real time it sends nothing until it hears the plant (a frame of the plant's).
 * It exits 0 once the plant, heard at least once, has been silent for 2 s (or on SIGINT/SIGTERM).
 *
 * Build: cc -std=c99 -O2 -Wall -Wextra -o c_tcm c_tcm.c
 * As a library without SocketCAN (the tests call its codec through ctypes):
 *        cc -std=c99 -shared -fPIC -DC_TCM_LIB -o libc_tcm.so c_tcm.c
 */
#define _DEFAULT_SOURCE
#include <stdint.h>
#include <stdio.h>
#include <string.h>

/* ---- the contract: identifiers, plant figures (plant/params.toml) ---------------------------- */
enum {
    ID_CLUTCH_CMD = 0x080, ID_ACT_FB = 0x090, ID_SHAFTS = 0x0A0, ID_TORQUE_REQ = 0x0B0,
    ID_ENGINE = 0x100, ID_VEHICLE = 0x120, ID_LEVER = 0x140, ID_STATUS = 0x1A0,
    ID_SIM_CLOCK = 0x6F0, ID_SIM_ACK = 0x6F1
};
enum { LEVER_P = 0, LEVER_R = 1, LEVER_N = 2, LEVER_D = 3, LEVER_S = 4, LEVER_M = 5 };
enum { MODE_LIMP = 6, SYNCHRONIZING = 8 };
enum { PH_NONE = 0, PH_PRESELECT = 1, PH_TORQUE = 2, PH_INERTIA = 3, PH_FINISH = 4, PH_LAUNCH = 5 };

#define CYCLE_S         0.01
#define TIMEOUT_CYCLES  3        /* a message is lost after 3 cycles without a valid frame */
#define RPM             0.10471975511965977   /* rad/s per rpm */
#define J_ENGINE        0.20     /* engine + clutch drum inertia, kg m^2 */
#define K_CLUTCH        0.062    /* N m per N of a slipping clutch: mu 0.31 x 2 faces x R_m 0.1013 m (eq. 3.15) */
#define F_MAX           6000.0   /* actuator saturation, N */
#define F_CLAMP         4000.0   /* a locked clutch: 324 N m static capacity, 1.6 x engine peak */
#define TORQUE_PHASE_S  0.25     /* crossover duration */
#define INERTIA_S       0.30     /* the engine is brought to the new gear's speed in this time */
#define FD_S1           3.894    /* final drive of output shaft S1 (OutputShaftSpeed) */
#define TYRE_R          0.316

/* upshift g -> g+1 above this vehicle speed [km/h], at 0 % and at 100 % pedal (linear between) */
static const double UP_KMH_0[5] = {16.0, 25.0, 37.0, 51.0, 67.0};
static const double UP_KMH_100[5] = {46.0, 74.0, 104.0, 150.0, 200.0};

/* ---- CRC-8 SAE J1850 over the data id (id low byte, id high byte) and bytes 1..7 ------------- */
uint8_t crc8(const uint8_t *data, int len)
{
    uint8_t crc = 0xFF;
    for (int i = 0; i < len; i++) {
        crc ^= data[i];
        for (int b = 0; b < 8; b++)
            crc = (uint8_t)((crc & 0x80) ? (crc << 1) ^ 0x1D : crc << 1);
    }
    return (uint8_t)(crc ^ 0xFF);
}

uint8_t frame_crc(uint32_t id, const uint8_t d[8])
{
    uint8_t buf[9] = {(uint8_t)(id & 0xFF), (uint8_t)(id >> 8)};
    memcpy(buf + 2, d + 1, 7);
    return crc8(buf, 9);
}

/* ---- Intel (little-endian) signals: raw bits and physical values ----------------------------- */
static uint64_t load64(const uint8_t d[8]) { uint64_t v = 0; for (int i = 7; i >= 0; i--) v = v << 8 | d[i]; return v; }
static void store64(uint8_t d[8], uint64_t v) { for (int i = 0; i < 8; i++) { d[i] = (uint8_t)v; v >>= 8; } }
static uint64_t mask(int len) { return len >= 64 ? ~0ull : (1ull << len) - 1; }

/* Physical value of a signal; *ok = 0 when outside the DBC's [lo, hi]. */
static double get_sig(const uint8_t d[8], int start, int len, int is_signed, double scale, double offset,
                      double lo, double hi, int *ok)
{
    uint64_t raw = (load64(d) >> start) & mask(len);
    double v = (double)raw;
    if (is_signed && (raw >> (len - 1)))
        v = (double)raw - (double)(1ull << len);
    v = v * scale + offset;
    if (v < lo - 1e-9 || v > hi + 1e-9)
        *ok = 0;
    return v;
}

/* Writes a physical value, held within the DBC's [lo, hi], rounded to the nearest raw step. */
static void set_sig(uint8_t d[8], int start, int len, double scale, double offset, double lo, double hi, double v)
{
    v = v < lo ? lo : v > hi ? hi : v;
    double r = (v - offset) / scale;
    int64_t raw = (int64_t)(r < 0 ? r - 0.5 : r + 0.5);
    uint64_t u = (uint64_t)raw & mask(len);
    store64(d, (load64(d) & ~(mask(len) << start)) | u << start);
}

/* CRC in byte 0, counter in bits 8..11: the last step of every pack_*() */
static void seal(uint32_t id, uint8_t d[8], unsigned counter)
{
    d[1] = (uint8_t)((d[1] & 0xF0) | (counter & 0x0F));
    d[0] = frame_crc(id, d);
}

/* ---- the messages (field order = the DBC's signal order) ------------------------------------- */
struct clutch_cmd { int sync_p1, sync_p2; double force_c1, force_c2, sync_force_p1, sync_force_p2; };
struct torque_req { int mode; double value; };
struct status {
    int current_gear, target_gear, shift_active, shift_phase, presel_p1, presel_p2, drive_mode, shift_type;
    int fault_engine, fault_vehicle, fault_shafts, fault_actuator, fault_lever, temp_warning, temp_critical;
    int limp_home, refused, refuse_reason;
    double temp_c1, temp_c2;
};
struct sim_ack { uint32_t tick; };
struct act_fb { int sync_p1, sync_p2; double force_c1, force_c2, temp_c1, temp_c2; };
struct shafts { double in1_rpm, in2_rpm, out_rpm; };
struct engine { int running, idle, intervention; double speed_rpm, torque_nm, demand_nm, app_pct; };
struct vehicle { int brake_pressed; double speed_kmh, brake_pct, steering_deg, accel; };
struct lever { int position, tip_up, tip_down; };
struct sim_clock { int mode; uint32_t tick; };

void pack_clutch_cmd(const struct clutch_cmd *m, unsigned counter, uint8_t d[8])
{
    memset(d, 0, 8);
    set_sig(d, 12, 4, 1, 0, 0, 7, m->sync_p1);
    set_sig(d, 16, 14, 0.5, 0, 0, 8000, m->force_c1);
    set_sig(d, 30, 14, 0.5, 0, 0, 8000, m->force_c2);
    set_sig(d, 44, 4, 1, 0, 0, 7, m->sync_p2);
    set_sig(d, 48, 8, 10, 0, 0, 2550, m->sync_force_p1);
    set_sig(d, 56, 8, 10, 0, 0, 2550, m->sync_force_p2);
    seal(ID_CLUTCH_CMD, d, counter);
}

void pack_torque_req(const struct torque_req *m, unsigned counter, uint8_t d[8])
{
    memset(d, 0, 8);
    set_sig(d, 12, 2, 1, 0, 0, 2, m->mode);
    set_sig(d, 16, 12, 0.5, -400, -400, 600, m->value);
    seal(ID_TORQUE_REQ, d, counter);
}

void pack_status(const struct status *m, unsigned counter, uint8_t d[8])
{
    memset(d, 0, 8);
    set_sig(d, 12, 4, 1, 0, 0, 8, m->current_gear);
    set_sig(d, 16, 4, 1, 0, 0, 8, m->target_gear);
    set_sig(d, 20, 1, 1, 0, 0, 1, m->shift_active);
    set_sig(d, 21, 3, 1, 0, 0, 5, m->shift_phase);
    set_sig(d, 24, 4, 1, 0, 0, 7, m->presel_p1);
    set_sig(d, 28, 4, 1, 0, 0, 7, m->presel_p2);
    set_sig(d, 32, 3, 1, 0, 0, 6, m->drive_mode);
    set_sig(d, 35, 3, 1, 0, 0, 4, m->shift_type);
    const int bits[] = {m->fault_engine, m->fault_vehicle, m->fault_shafts, m->fault_actuator, m->fault_lever,
                        m->temp_warning, m->temp_critical, m->limp_home, m->refused};
    for (int i = 0; i < 9; i++)                              /* one-bit flags in bits 38..46 */
        set_sig(d, 38 + i, 1, 1, 0, 0, 1, bits[i]);
    set_sig(d, 47, 3, 1, 0, 0, 5, m->refuse_reason);
    set_sig(d, 50, 7, 4, -40, -40, 468, m->temp_c1);
    set_sig(d, 57, 7, 4, -40, -40, 468, m->temp_c2);
    seal(ID_STATUS, d, counter);
}

void pack_sim_ack(const struct sim_ack *m, unsigned counter, uint8_t d[8])
{
    memset(d, 0, 8);
    set_sig(d, 16, 32, 1, 0, 0, 4294967295.0, m->tick);
    seal(ID_SIM_ACK, d, counter);
}

/* unpack_*(): 1 when every signal is within its DBC range, else 0 (the frame is dropped) */
int unpack_act_fb(const uint8_t d[8], struct act_fb *m)
{
    int ok = 1;
    m->sync_p1 = (int)get_sig(d, 12, 4, 0, 1, 0, 0, 8, &ok);
    m->force_c1 = get_sig(d, 16, 14, 0, 0.5, 0, 0, 8000, &ok);
    m->force_c2 = get_sig(d, 30, 14, 0, 0.5, 0, 0, 8000, &ok);
    m->sync_p2 = (int)get_sig(d, 44, 4, 0, 1, 0, 0, 8, &ok);
    m->temp_c1 = get_sig(d, 48, 8, 0, 2, -40, -40, 470, &ok);
    m->temp_c2 = get_sig(d, 56, 8, 0, 2, -40, -40, 470, &ok);
    return ok;
}

int unpack_shafts(const uint8_t d[8], struct shafts *m)
{
    int ok = 1;
    m->in1_rpm = get_sig(d, 16, 16, 0, 0.25, 0, 0, 16000, &ok);
    m->in2_rpm = get_sig(d, 32, 16, 0, 0.25, 0, 0, 16000, &ok);
    m->out_rpm = get_sig(d, 48, 16, 1, 0.25, 0, -8000, 8000, &ok);
    return ok;
}

int unpack_engine(const uint8_t d[8], struct engine *m)
{
    int ok = 1;
    m->running = (int)get_sig(d, 12, 1, 0, 1, 0, 0, 1, &ok);
    m->idle = (int)get_sig(d, 13, 1, 0, 1, 0, 0, 1, &ok);
    m->intervention = (int)get_sig(d, 14, 1, 0, 1, 0, 0, 1, &ok);
    m->speed_rpm = get_sig(d, 16, 16, 0, 0.25, 0, 0, 16000, &ok);
    m->torque_nm = get_sig(d, 32, 12, 0, 0.5, -400, -400, 600, &ok);
    m->demand_nm = get_sig(d, 44, 12, 0, 0.5, -400, -400, 600, &ok);
    m->app_pct = get_sig(d, 56, 8, 0, 0.4, 0, 0, 100, &ok);
    return ok;
}

int unpack_vehicle(const uint8_t d[8], struct vehicle *m)
{
    int ok = 1;
    m->brake_pressed = (int)get_sig(d, 12, 1, 0, 1, 0, 0, 1, &ok);
    m->speed_kmh = get_sig(d, 16, 16, 0, 0.01, 0, 0, 300, &ok);
    m->brake_pct = get_sig(d, 32, 8, 0, 0.4, 0, 0, 100, &ok);
    m->steering_deg = get_sig(d, 40, 16, 1, 0.1, 0, -780, 780, &ok);
    m->accel = get_sig(d, 56, 8, 1, 0.1, 0, -12.8, 12.7, &ok);
    return ok;
}

int unpack_lever(const uint8_t d[8], struct lever *m)
{
    int ok = 1;
    m->position = (int)get_sig(d, 12, 4, 0, 1, 0, 0, 15, &ok);
    m->tip_up = (int)get_sig(d, 16, 1, 0, 1, 0, 0, 1, &ok);
    m->tip_down = (int)get_sig(d, 17, 1, 0, 1, 0, 0, 1, &ok);
    return ok;
}

int unpack_sim_clock(const uint8_t d[8], struct sim_clock *m)
{
    int ok = 1;
    m->mode = (int)get_sig(d, 12, 1, 0, 1, 0, 0, 1, &ok);
    m->tick = (uint32_t)get_sig(d, 16, 32, 0, 1, 0, 0, 4294967295.0, &ok);
    return ok;
}

/* ---- receive checks: DLC, CRC, counter; the E2E window; timeouts in cycles ------------------- */
struct rx {
    int seen, age, last_counter, invalid, good_run;
    unsigned history;                    /* the last 10 frames, 1 = dropped for CRC, counter or DLC */
    unsigned long crc_errors, counter_errors, dlc_errors, range_errors;
};

/* E2E check of one frame: 1 = use it. A message with more than 2 of its last 10 frames dropped
 * is invalid until 10 good frames came in a row. */
int rx_check(struct rx *s, uint32_t id, const uint8_t *d, int dlc)
{
    int bad = 0;
    if (dlc != 8) {
        s->dlc_errors++; bad = 1;
    } else if (frame_crc(id, d) != d[0]) {
        s->crc_errors++; bad = 1;
    } else {
        int c = d[1] & 0x0F;
        if (s->seen && c != ((s->last_counter + 1) & 0x0F)) { s->counter_errors++; bad = 1; }
        s->last_counter = c;
        s->seen = 1;
    }
    s->history = ((s->history << 1) | (unsigned)bad) & 0x3FF;
    int dropped = 0;
    for (unsigned h = s->history; h; h >>= 1) dropped += h & 1;
    if (dropped > 2) s->invalid = 1;
    s->good_run = bad ? 0 : s->good_run + 1;
    if (s->invalid && s->good_run >= 10) s->invalid = 0;
    return !bad && !s->invalid;
}

/* ---- the TCM ----------------------------------------------------------------------------------- */
enum rx_index { RX_ENGINE, RX_VEHICLE, RX_LEVER, RX_SHAFTS, RX_ACT_FB, RX_CLOCK, RX_N };
enum state { ST_WAIT, ST_NEUTRAL, ST_LAUNCH, ST_DRIVE, ST_SHIFT, ST_LIMP };

struct tcm {
    struct rx rx[RX_N];
    struct engine eng; struct vehicle veh; struct lever lev; struct shafts sh; struct act_fb fb;
    int state, phase, gear, target, closing, ok_cycles, sync[3];
    double t_s, w_ref, integ, ramp, rate, f[3];
    struct clutch_cmd cmd; struct torque_req trq; struct status st;
};

static double clampd(double x, double lo, double hi) { return x < lo ? lo : x > hi ? hi : x; }
static double absd(double x) { return x < 0 ? -x : x; }
static int shaft_of(int gear) { return (gear == 1 || gear == 3 || gear == 5) ? 1 : 2; }
static int other_shaft(int shaft) { return 3 - shaft; }
static double shaft_rpm(const struct tcm *t, int shaft) { return shaft == 1 ? t->sh.in1_rpm : t->sh.in2_rpm; }
static int engaged(const struct tcm *t, int shaft) { return shaft == 1 ? t->fb.sync_p1 : t->fb.sync_p2; }

static double up_kmh(int gear, double app_pct)
{
    double a = clampd(app_pct / 100.0, 0.0, 1.0);
    return UP_KMH_0[gear - 1] + a * (UP_KMH_100[gear - 1] - UP_KMH_0[gear - 1]);
}

/* the gear to drive off or re-engage in at this speed */
static int gear_for_speed(double v_kmh, double app_pct)
{
    int g = 1;
    while (g < 6 && v_kmh > up_kmh(g, app_pct) - 3.0) g++;
    return g;
}

/* Engine-speed control through one slipping clutch (launch, inertia phase): the clutch takes the
 * engine's torque less what the reference's acceleration needs, plus a PI on the speed error.
 * Returns the normal force; the clutch's torque acts against the slip, so only a torque of the
 * slip's sign can be commanded. */
static double speed_control(struct tcm *t, int shaft, double dw_ref_rpm_s, double dt)
{
    double err = (t->eng.speed_rpm - t->w_ref) * RPM;                    /* rad/s, > 0: engine too fast */
    t->integ = clampd(t->integ + 12.0 * err * dt, -120.0, 120.0);
    double torque = t->eng.torque_nm - J_ENGINE * dw_ref_rpm_s * RPM + 2.0 * err + t->integ;
    double slip = t->eng.speed_rpm - shaft_rpm(t, shaft);
    if (slip < 0) torque = -torque;
    return clampd(torque / K_CLUTCH, 0.0, F_MAX);
}

static void ramp_to(double *x, double target, double rate, double dt)
{
    *x = *x < target ? (*x + rate * dt > target ? target : *x + rate * dt)
                     : (*x - rate * dt < target ? target : *x - rate * dt);
}

static void enter(struct tcm *t, int state, int phase)
{
    static const char *names[] = {"wait", "neutral", "launch", "drive", "shift", "limp-home"};
    if (t->state != state)
        fprintf(stderr, "c_tcm: %8.2f s  %-9s gear %d -> %d, %.1f km/h, engine %.0f rpm\n", t->t_s, names[state],
                t->gear, t->target, t->veh.speed_kmh, t->eng.speed_rpm);
    t->state = state;
    t->phase = phase;
}

/* One 10 ms cycle (dt = the cycles elapsed x 10 ms): inputs valid? -> state machine -> outputs. */
void tcm_step(struct tcm *t, double dt)
{
    int lost[RX_N];
    for (int i = 0; i < RX_CLOCK; i++)
        lost[i] = !t->rx[i].seen || t->rx[i].invalid || t->rx[i].age >= TIMEOUT_CYCLES;
    t->st.fault_engine = lost[RX_ENGINE];
    t->st.fault_vehicle = lost[RX_VEHICLE];
    t->st.fault_lever = lost[RX_LEVER];
    t->st.fault_shafts = lost[RX_SHAFTS];
    t->st.fault_actuator = lost[RX_ACT_FB];
    int critical = lost[RX_ENGINE] || lost[RX_LEVER] || lost[RX_SHAFTS] || lost[RX_ACT_FB];
    if (lost[RX_VEHICLE])                             /* substitute: vehicle speed from the output shaft */
        t->veh.speed_kmh = absd(t->sh.out_rpm) * RPM / FD_S1 * TYRE_R * 3.6;
    t->ok_cycles = critical ? 0 : t->ok_cycles + 1;

    double app = t->eng.app_pct, v = t->veh.speed_kmh, w_e = t->eng.speed_rpm;
    int drive = t->lev.position == LEVER_D || t->lev.position == LEVER_S || t->lev.position == LEVER_M;
    t->trq.mode = 0;
    t->trq.value = 0;

    if (t->state == ST_WAIT && !critical)
        enter(t, ST_NEUTRAL, PH_NONE);
    else if (t->state != ST_WAIT && t->state != ST_LIMP && critical) {
        fprintf(stderr, "c_tcm: %8.2f s  lost:%s%s%s%s\n", t->t_s, lost[RX_ENGINE] ? " ECM_EngineData" : "",
                lost[RX_LEVER] ? " GSM_Lever" : "", lost[RX_SHAFTS] ? " HIL_ShaftSpeeds" : "",
                lost[RX_ACT_FB] ? " HIL_ActuatorFeedback" : "");
        enter(t, ST_LIMP, PH_NONE);
    }
    else if (t->state == ST_LIMP && t->ok_cycles >= 50)            /* inputs back for 0.5 s */
        enter(t, ST_NEUTRAL, PH_NONE);
    if (t->state != ST_NEUTRAL && t->state != ST_WAIT && t->state != ST_LIMP && !drive)
        enter(t, ST_NEUTRAL, PH_NONE);

    switch (t->state) {
    case ST_WAIT:                                     /* nothing heard yet: open, first gears selected */
    case ST_LIMP:                                     /* fail-safe: both clutches open, selections held */
        t->f[1] = t->f[2] = 0;
        if (t->state == ST_WAIT) { t->sync[1] = 1; t->sync[2] = 2; }
        break;
    case ST_NEUTRAL: {                                /* open; the gear for this speed selected */
        t->f[1] = t->f[2] = 0;
        int g = gear_for_speed(v, app), s = shaft_of(g);
        t->gear = t->target = g;
        t->sync[s] = g;
        t->sync[other_shaft(s)] = g < 6 ? g + 1 : g - 1;
        if (drive && app > 3.0 && engaged(t, s) == g) {
            t->w_ref = w_e;
            t->integ = 0;
            t->closing = 0;
            enter(t, ST_LAUNCH, PH_LAUNCH);
        }
        break;
    }
    case ST_LAUNCH: {                                 /* engine-speed control until the slip is small */
        int s = shaft_of(t->gear);
        double w_s = shaft_rpm(t, s);
        double goal = 1000.0 + 25.0 * app;          /* 3000 rpm at 80 % pedal */
        if (goal < w_s) goal = w_s;                   /* rolling: aim at the shaft */
        double before = t->w_ref;
        ramp_to(&t->w_ref, goal, 1500.0, dt);
        double force = speed_control(t, s, (t->w_ref - before) / dt, dt);
        if (!t->closing && absd(w_e - w_s) < 150.0 && w_s > 800.0)
            t->closing = 1;
        if (t->closing) {                             /* final approach: clamp it */
            ramp_to(&t->f[s], F_CLAMP, 8000.0, dt);
            if (t->f[s] >= F_CLAMP && absd(w_e - w_s) < 20.0)
                enter(t, ST_DRIVE, PH_NONE);
        } else {
            t->f[s] = force;
        }
        t->f[other_shaft(s)] = 0;
        if (app <= 1.0 && !t->closing)                /* pedal released before the lock: open again */
            enter(t, ST_NEUTRAL, PH_NONE);
        break;
    }
    case ST_DRIVE: {                                  /* clamped; next gear up preselected beside it */
        int s = shaft_of(t->gear), o = other_shaft(s);
        t->target = t->gear;
        t->f[s] = F_CLAMP;
        t->f[o] = 0;
        t->sync[s] = t->gear;
        if (t->gear < 6) t->sync[o] = t->gear + 1;
        if (w_e < 1000.0) {                           /* about to stall: open, re-engage lower */
            enter(t, ST_NEUTRAL, PH_NONE);
        } else if (t->gear < 6 && v > up_kmh(t->gear, app)) {
            t->target = t->gear + 1;
            t->st.shift_type = app > 5.0 ? 1 : 2;    /* power-on / power-off upshift */
            enter(t, ST_SHIFT, PH_PRESELECT);
        }
        break;
    }
    case ST_SHIFT: {                                  /* crossover from gear (off-going) to target */
        int off = shaft_of(t->gear), on = shaft_of(t->target);
        double w_on = shaft_rpm(t, on), t_eng = t->eng.torque_nm > 20.0 ? t->eng.torque_nm : 20.0;
        t->sync[on] = t->target;
        if (t->phase == PH_PRESELECT) {               /* the on-coming gear must be engaged first */
            t->f[off] = F_CLAMP;
            t->f[on] = 0;
            if (engaged(t, on) == t->target) {
                t->ramp = 0;
                t->phase = PH_TORQUE;
            }
        } else if (t->phase == PH_TORQUE) {           /* on-coming takes the torque, off-going lets go */
            t->ramp = clampd(t->ramp + dt / TORQUE_PHASE_S, 0.0, 1.0);
            t->f[on] = clampd(t->ramp * t_eng / K_CLUTCH, 0.0, F_MAX);
            t->f[off] = F_CLAMP * (1.0 - t->ramp);
            if (t->ramp >= 1.0) {
                t->w_ref = w_e;
                t->integ = 0;
                t->rate = (w_e - w_on) / INERTIA_S;
                if (t->rate < 500.0) t->rate = 500.0;
                t->ramp = 0;                          /* time spent in the inertia phase from here */
                t->phase = PH_INERTIA;
            }
        } else if (t->phase == PH_INERTIA) {          /* engine pulled down to the on-coming shaft */
            double before = t->w_ref;
            ramp_to(&t->w_ref, w_on, t->rate, dt);
            t->f[off] = 0;
            t->f[on] = speed_control(t, on, (t->w_ref - before) / dt, dt);
            t->trq.mode = 1;                          /* limit: half the driver's torque meanwhile */
            t->trq.value = 0.5 * t->eng.demand_nm;
            t->ramp += dt;
            if (absd(w_e - w_on) < 50.0 || t->ramp > 1.5)
                t->phase = PH_FINISH;
        } else {                                      /* PH_FINISH: clamp the on-coming clutch */
            t->f[off] = 0;
            ramp_to(&t->f[on], F_CLAMP, 20000.0, dt);
            if (t->f[on] >= F_CLAMP) {
                t->gear = t->target;
                t->st.shift_type = 0;
                enter(t, ST_DRIVE, PH_NONE);
            }
        }
        break;
    }
    }

    /* outputs */
    t->cmd.sync_p1 = t->sync[1];
    t->cmd.sync_p2 = t->sync[2];
    t->cmd.force_c1 = t->f[1];
    t->cmd.force_c2 = t->f[2];
    t->cmd.sync_force_p1 = t->cmd.sync_force_p2 = 0;          /* 0 = the fork's full force */
    struct status *st = &t->st;
    st->current_gear = (t->state == ST_WAIT || (t->state == ST_NEUTRAL && !drive)) ? 0 : t->gear;
    st->target_gear = t->state == ST_SHIFT ? t->target : st->current_gear;
    st->shift_active = t->state == ST_SHIFT;
    st->shift_phase = t->phase;
    if (t->state != ST_SHIFT) st->shift_type = 0;
    st->presel_p1 = t->sync[1];
    st->presel_p2 = t->sync[2];
    st->limp_home = t->state == ST_LIMP;
    st->drive_mode = st->limp_home ? MODE_LIMP : drive ? LEVER_D : t->lev.position == LEVER_P ? LEVER_P : LEVER_N;
    st->temp_c1 = t->fb.temp_c1;                   /* HIL shortcut: a production TCM estimates these */
    st->temp_c2 = t->fb.temp_c2;
    st->temp_warning = st->temp_c1 > 250 || st->temp_c2 > 250;
    st->temp_critical = st->temp_c1 > 350 || st->temp_c2 > 350;
    for (int i = 0; i < RX_CLOCK; i++)
        t->rx[i].age += (int)(dt / CYCLE_S + 0.5);
    t->t_s += dt;
}

/* A plant frame: checked, unpacked into the TCM's inputs. Returns the rx index, or -1 (not ours). */
int tcm_receive(struct tcm *t, uint32_t id, const uint8_t *d, int dlc)
{
    static const uint32_t ids[RX_N] = {ID_ENGINE, ID_VEHICLE, ID_LEVER, ID_SHAFTS, ID_ACT_FB, ID_SIM_CLOCK};
    int i = 0;
    while (i < RX_N && ids[i] != id) i++;
    if (i == RX_N || i == RX_CLOCK) return i == RX_N ? -1 : i;
    if (!rx_check(&t->rx[i], id, d, dlc)) return i;
    struct engine e; struct vehicle v; struct lever l; struct shafts s; struct act_fb f;
    int ok = i == RX_ENGINE ? unpack_engine(d, &e) : i == RX_VEHICLE ? unpack_vehicle(d, &v)
           : i == RX_LEVER ? unpack_lever(d, &l) : i == RX_SHAFTS ? unpack_shafts(d, &s) : unpack_act_fb(d, &f);
    if (!ok) { t->rx[i].range_errors++; return i; }
    if (i == RX_ENGINE) t->eng = e;
    else if (i == RX_VEHICLE) t->veh = v;
    else if (i == RX_LEVER) t->lev = l;
    else if (i == RX_SHAFTS) t->sh = s;
    else t->fb = f;
    t->rx[i].age = 0;
    return i;
}

#ifndef C_TCM_LIB
/* ---- SocketCAN, the 10 ms timer, the main loop --------------------------------------------------- */
#include <errno.h>
#include <net/if.h>
#include <poll.h>
#include <signal.h>
#include <sys/ioctl.h>
#include <sys/socket.h>
#include <sys/timerfd.h>
#include <time.h>
#include <unistd.h>
#include <linux/can.h>
#include <linux/can/raw.h>

static volatile sig_atomic_t stop_requested;
static void on_signal(int sig) { (void)sig; stop_requested = 1; }

static double wall_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + ts.tv_nsec * 1e-9;
}

static int send_frame(int sock, uint32_t id, const uint8_t d[8])
{
    struct can_frame fr;
    memset(&fr, 0, sizeof fr);
    fr.can_id = id;
    fr.can_dlc = 8;
    memcpy(fr.data, d, 8);
    for (int tries = 0; tries < 200; tries++) {          /* a full tx queue (ENOBUFS): wait a little */
        if (write(sock, &fr, sizeof fr) == (ssize_t)sizeof fr) return 0;
        if (errno != ENOBUFS && errno != EINTR) break;
        struct timespec pause = {0, 500000};
        nanosleep(&pause, NULL);
    }
    perror("c_tcm: write");
    return -1;
}

static unsigned tx_counter[4];

static void send_cycle(int sock, const struct tcm *t)
{
    uint8_t d[8];
    pack_clutch_cmd(&t->cmd, tx_counter[0]++, d);
    send_frame(sock, ID_CLUTCH_CMD, d);
    pack_torque_req(&t->trq, tx_counter[1]++, d);
    send_frame(sock, ID_TORQUE_REQ, d);
    pack_status(&t->st, tx_counter[2]++, d);
    send_frame(sock, ID_STATUS, d);
}

static void set_timer(int tfd, int on)
{
    struct itimerspec it = {{0, on ? 10000000 : 0}, {0, on ? 10000000 : 0}};
    timerfd_settime(tfd, 0, &it, NULL);
}

/* HIL_SimClock: the virtual-time rule of the DBC (CM_ BO_ 1776). */
struct vtime { int on; int64_t last_tick; unsigned long ticks, e2e_errors; };

static void on_sim_clock(int sock, int tfd, struct tcm *t, struct vtime *vt, const struct can_frame *fr)
{
    struct sim_clock clk;
    if (fr->can_dlc != 8 || !unpack_sim_clock(fr->data, &clk))
        return;
    if (clk.mode == 0) {                                /* real time: back to the own timer */
        if (vt->on) { vt->on = 0; set_timer(tfd, 1); }
        return;
    }
    if ((int64_t)clk.tick <= vt->last_tick)             /* a tick already run (the start-up repeats) */
        return;
    if (!rx_check(&t->rx[RX_CLOCK], fr->can_id, fr->data, 8))
        vt->e2e_errors++;                                /* reported, never a reason to skip a tick */
    if (!vt->on) {                                      /* simulated time 0: start as from power-up */
        struct rx clock_rx = t->rx[RX_CLOCK];
        vt->on = 1;
        set_timer(tfd, 0);
        memset(t, 0, sizeof *t);
        memset(tx_counter, 0, sizeof tx_counter);
        t->rx[RX_CLOCK] = clock_rx;
        fprintf(stderr, "c_tcm: virtual time from SimTick %lu\n", (unsigned long)clk.tick);
    }
    int64_t n = vt->last_tick < 0 ? 1 : (int64_t)clk.tick - vt->last_tick;   /* > 1: ticks were skipped */
    tcm_step(t, (double)n * CYCLE_S);
    send_cycle(sock, t);
    uint8_t d[8];
    struct sim_ack ack = {clk.tick};
    pack_sim_ack(&ack, tx_counter[3]++, d);
    send_frame(sock, ID_SIM_ACK, d);
    vt->last_tick = clk.tick;
    vt->ticks++;
}

int main(int argc, char **argv)
{
    if (argc != 2) {
        fprintf(stderr, "usage: %s IFACE   (a SocketCAN interface, e.g. vcan0)\n", argv[0]);
        return 2;
    }
    int sock = socket(PF_CAN, SOCK_RAW, CAN_RAW);
    struct ifreq ifr;
    memset(&ifr, 0, sizeof ifr);
    strncpy(ifr.ifr_name, argv[1], IFNAMSIZ - 1);
    if (sock < 0 || ioctl(sock, SIOCGIFINDEX, &ifr) < 0) {
        perror("c_tcm: socket/interface");
        return 1;
    }
    struct sockaddr_can addr;
    memset(&addr, 0, sizeof addr);
    addr.can_family = AF_CAN;
    addr.can_ifindex = ifr.ifr_ifindex;
    if (bind(sock, (struct sockaddr *)&addr, sizeof addr) < 0) {
        perror("c_tcm: bind");
        return 1;
    }
    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_signal;                         /* no SA_RESTART: poll() returns EINTR */
    sigaction(SIGINT, &sa, NULL);
    sigaction(SIGTERM, &sa, NULL);

    int tfd = timerfd_create(CLOCK_MONOTONIC, 0);
    set_timer(tfd, 1);
    static struct tcm t;                               /* zero: ST_WAIT, nothing seen */
    struct vtime vt = {0, -1, 0, 0};
    int heard = 0;
    unsigned long cycles = 0;
    double last_heard = 0;
    fprintf(stderr, "c_tcm: on %s, own 10 ms timer until HIL_SimClock\n", argv[1]);

    while (!stop_requested) {
        struct pollfd pf[2] = {{sock, POLLIN, 0}, {tfd, POLLIN, 0}};
        if (poll(pf, 2, 100) < 0 && errno != EINTR) { perror("c_tcm: poll"); break; }
        double now = wall_s();
        struct can_frame fr;                           /* every frame queued, in order, before a cycle */
        while ((pf[0].revents & POLLIN) && recv(sock, &fr, sizeof fr, MSG_DONTWAIT) == (ssize_t)sizeof fr) {
            if (fr.can_id & (CAN_EFF_FLAG | CAN_RTR_FLAG | CAN_ERR_FLAG))
                continue;
            int i = tcm_receive(&t, fr.can_id, fr.data, fr.can_dlc);
            if (i >= 0) { heard = 1; last_heard = now; }
            if (i == RX_CLOCK)
                on_sim_clock(sock, tfd, &t, &vt, &fr);   /* virtual time: the cycle runs here */
        }
        if (!vt.on && (pf[1].revents & POLLIN)) {
            uint64_t expired = 0;
            if (read(tfd, &expired, sizeof expired) == (ssize_t)sizeof expired && expired > 0 && heard) {
                tcm_step(&t, (double)expired * CYCLE_S);       /* late: the missed cycles age the inputs */
                send_cycle(sock, &t);
                cycles++;
            }
        }
        if (heard && now - last_heard > 2.0) {
            fprintf(stderr, "c_tcm: plant silent for 2 s, stopping\n");
            break;
        }
    }
    unsigned long crc = 0, cnt = 0, dlc = 0, rng = 0;
    for (int i = 0; i < RX_N; i++) {
        crc += t.rx[i].crc_errors; cnt += t.rx[i].counter_errors;
        dlc += t.rx[i].dlc_errors; rng += t.rx[i].range_errors;
    }
    fprintf(stderr, "c_tcm: %lu cycles (%s), %lu ticks in virtual time, gear %d, dropped frames: crc %lu, "
            "counter %lu, dlc %lu, range %lu; HIL_SimClock E2E errors %lu\n", cycles + vt.ticks,
            vt.ticks ? "virtual time" : "real time", vt.ticks, t.gear, crc, cnt, dlc, rng, vt.e2e_errors);
    close(tfd);
    close(sock);
    return 0;
}
#endif
