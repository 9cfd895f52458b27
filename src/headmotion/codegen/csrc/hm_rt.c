/* hm_rt: the exported controller in a real-time loop against a device (headmotion device-sim),
 * over the wire protocol version 2 (docs/protocol.md).
 *
 *   hm_rt --device udp://127.0.0.1:PORT [--realtime] [--duration S] [--mode M] [--hold-force]
 *         [--key-file FILE] [--log FILE] [--state FILE]
 *
 * The same schedule as headmotion's Python loop (runtime/loop.py): pair (HELLO every 100 ms,
 * HKDF session), a first command with the drive off, warm-up exchanges until 25 of the last 50
 * were answered in time, then every period: sleep to the absolute deadline t0 + k Ts
 * (clock_nanosleep, TIMER_ABSTIME), send COMMAND k computed from the sample before, wait for
 * its SAMPLE until 0.9 Ts after the deadline (on time within late_margin Ts), run hm_step on
 * it, or on a missing sample. The run ends as the Python loop's does: the procedure finished
 * (and 0.5 s more), or the duration over (a RETRACT first when in contact), or the device gone.
 * SIGINT and SIGTERM end it as its duration would. With --realtime it asks for SCHED_FIFO 50 and mlockall, and says what it got. Everything is
 * allocated before the device is opened: the loop itself allocates nothing. --log writes
 * every period's row (the fields of runtime.logs.LogRow, float64) from a fixed ring when the
 * run ends; --state the controller's final state vector (one value a line), from which
 * `headmotion run --engine c` takes the verdict with the same outcome function as the Python
 * loop. stdout gets one JSON object; a usage or device error is one line on stderr, exit 2. */
#define _GNU_SOURCE
#include "headmotion_controller.h"
#include "hm_wire.h"

#include <arpa/inet.h>
#include <errno.h>
#include <math.h>
#include <netinet/in.h>
#include <poll.h>
#include <sched.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <sys/random.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

#define SYNC_SAMPLES 50
#define MAX_PERIODS (15 * 60 * 1000 + 20000)
#define MAX_EVENTS 4096
#define LOG_FIELDS 20

typedef struct {
    double t_s;
    int step;
    int mode;
    int64_t alarms;
} event;

/* everything the loop touches, allocated before it starts */
static double jitter_ns[MAX_PERIODS];
static double compute_ns[MAX_PERIODS];
static double log_rows[MAX_PERIODS][LOG_FIELDS];
static event events[MAX_EVENTS];
static uint8_t answered[HM_SEQ_WINDOW];
/* SIGINT or SIGTERM: the run ends as when its duration is over (a RETRACT first if in
   contact), as `headmotion run` does on Ctrl-C */
static volatile sig_atomic_t stop_requested = 0;

static void on_signal(int signal_number)
{
    (void)signal_number;
    stop_requested = 1;
}

typedef struct {
    int fd;
    hm_keys keys;
    uint32_t expected;    /* the seq of the command whose answer is awaited */
    int awaiting;         /* the last command is unanswered */
    int64_t last_seq;     /* last accepted SAMPLE seq (-1: none) */
    uint64_t last_time;   /* last accepted SAMPLE time_ns */
    int have_time;
    hm_packet sample;     /* the last fresh sample */
    long lost, late, duplicate, bad_checksum, rejected;
} link_t;

static int64_t now_ns(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (int64_t)t.tv_sec * 1000000000 + (int64_t)t.tv_nsec;
}

static void sleep_until(int64_t deadline)
{
    struct timespec t;
    t.tv_sec = (time_t)(deadline / 1000000000);
    t.tv_nsec = (long)(deadline % 1000000000);
    while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &t, NULL) == EINTR) {
    }
}

static int fail(const char *what, const char *detail)
{
    fprintf(stderr, "hm_rt: %s%s\n", what, detail);
    return 2;
}

/* wait for one datagram until `deadline`; returns its length, 0 on timeout */
static ssize_t receive(int fd, uint8_t *buffer, size_t size, int64_t deadline)
{
    for (;;) {
        struct pollfd p;
        struct timespec wait;
        int64_t left = deadline - now_ns();
        ssize_t n;
        if (left <= 0) {
            left = 0;
        }
        p.fd = fd;
        p.events = POLLIN;
        wait.tv_sec = (time_t)(left / 1000000000);
        wait.tv_nsec = (long)(left % 1000000000);
        if (ppoll(&p, 1, &wait, NULL) <= 0) {
            if (left == 0) {
                return 0;
            }
            continue;
        }
        n = recv(fd, buffer, size, MSG_DONTWAIT);
        if (n > 0) {
            return n;
        }
        if (left == 0) {
            return 0;
        }
    }
}

static void send_command(link_t *l, uint32_t seq, int64_t t_ns, double stage_v, double cutter, int enable)
{
    uint8_t packet[HM_MAX_PACKET];
    size_t n = hm_build_command(packet, &l->keys, seq, (uint64_t)t_ns, stage_v, cutter,
                                enable ? HM_COMMAND_ENABLE : 0u);
    if (l->awaiting) {
        ++l->lost; /* for now: a late answer turns it into a late one */
    }
    l->expected = seq;
    l->awaiting = 1;
    answered[seq % HM_SEQ_WINDOW] = 0;
    (void)send(l->fd, packet, n, 0);
}

/* wait for the sample answering the last command until `deadline`: 1 when it came */
static int read_sample(link_t *l, int64_t deadline)
{
    uint8_t buffer[512];
    for (;;) {
        hm_packet p;
        enum hm_verdict v;
        ssize_t n = receive(l->fd, buffer, sizeof buffer, deadline);
        if (n <= 0) {
            return 0;
        }
        v = hm_parse(buffer, (size_t)n, &l->keys, 0, &p);
        if (v == HM_ACCEPT) {
            int64_t step = (int64_t)p.seq - l->last_seq;
            if (step <= 0 || step > (int64_t)HM_SEQ_WINDOW) {
                v = HM_REPLAYED;
            } else if (l->have_time && p.time_ns <= l->last_time) {
                v = HM_INVALID;
            }
        }
        if (v != HM_ACCEPT) {
            ++l->rejected;
            if (v == HM_BAD_CHECKSUM) {
                ++l->bad_checksum;
            }
            continue;
        }
        l->last_seq = (int64_t)p.seq;
        if (l->awaiting && p.answers == l->expected) {
            l->last_time = p.time_ns;
            l->have_time = 1;
            l->awaiting = 0;
            answered[p.answers % HM_SEQ_WINDOW] = 1;
            l->sample = p;
            return 1;
        }
        if (l->expected - p.answers < HM_SEQ_WINDOW && !answered[p.answers % HM_SEQ_WINDOW]) {
            answered[p.answers % HM_SEQ_WINDOW] = 1;
            --l->lost;
            ++l->late;
        } else {
            ++l->duplicate;
            ++l->rejected;
        }
    }
}

static int pair(link_t *l, int lockstep)
{
    uint8_t nonce[16];
    uint8_t packet[HM_MAX_PACKET];
    uint8_t buffer[512];
    int64_t give_up = now_ns() + (int64_t)(HM_RT_ANSWER_TIMEOUT_S * 1e9);
    uint32_t hello = 0;
    if (getrandom(nonce, sizeof nonce, 0) != (ssize_t)sizeof nonce) {
        return fail("no random source for the HELLO nonce", "");
    }
    while (now_ns() < give_up) {
        int64_t resend = now_ns() + 100000000;
        size_t n = hm_build_hello(packet, &l->keys, hello++, HM_RT_PERIOD_NS, nonce,
                                  lockstep ? HM_HELLO_LOCKSTEP : 0u);
        (void)send(l->fd, packet, n, 0);
        for (;;) {
            uint8_t device_nonce[16];
            hm_packet p;
            ssize_t got = receive(l->fd, buffer, sizeof buffer, resend < give_up ? resend : give_up);
            if (got <= 0) {
                break;
            }
            if (!hm_peek_hello_nonce(buffer, (size_t)got, &l->keys, device_nonce)) {
                continue;
            }
            if (buffer[16] == 0 && buffer[17] == 0 && buffer[18] == 0 && buffer[19] == 0 && buffer[20] == 0 &&
                buffer[21] == 0 && buffer[22] == 0 && buffer[23] == 0) {
                l->keys.session = 0; /* a refusal */
                if (hm_parse(buffer, (size_t)got, &l->keys, 1, &p) == HM_ACCEPT) {
                    fprintf(stderr,
                            "hm_rt: the device refused the pairing: it runs with a period of %llu ns and "
                            "lock-step %s, this run with %llu ns and lock-step %s\n",
                            (unsigned long long)p.period_ns, (p.flags & HM_HELLO_LOCKSTEP) ? "on" : "off",
                            (unsigned long long)HM_RT_PERIOD_NS, lockstep ? "on" : "off");
                    return 2;
                }
                continue;
            }
            hm_derive_session(&l->keys, nonce, device_nonce);
            if (hm_parse(buffer, (size_t)got, &l->keys, 1, &p) == HM_ACCEPT) {
                return 0;
            }
        }
    }
    fprintf(stderr, "hm_rt: the device did not answer within %g s\n", HM_RT_ANSWER_TIMEOUT_S);
    return 2;
}

static int compare(const void *a, const void *b)
{
    const double x = *(const double *)a;
    const double y = *(const double *)b;
    return (x > y) - (x < y);
}

static void percentiles(double *values, long n, double out[3])
{
    if (n <= 0) {
        out[0] = out[1] = out[2] = NAN;
        return;
    }
    qsort(values, (size_t)n, sizeof values[0], compare);
    out[0] = values[(long)(0.50 * (double)(n - 1))] / 1e3;
    out[1] = values[(long)(0.99 * (double)(n - 1))] / 1e3;
    out[2] = values[n - 1] / 1e3;
}

static void json_number(double v)
{
    if (isfinite(v)) {
        printf("%.6g", v);
    } else {
        printf("null");
    }
}

static int read_key(const char *path, hm_keys *k)
{
    FILE *f = fopen(path, "rb");
    uint8_t raw[HM_MAX_KEY + 64];
    size_t n, start = 0;
    if (f == NULL) {
        return fail("--key-file: cannot read ", path);
    }
    n = fread(raw, 1, sizeof raw, f);
    fclose(f);
    while (start < n && (raw[start] == ' ' || raw[start] == '\n' || raw[start] == '\t' || raw[start] == '\r')) {
        ++start;
    }
    while (n > start && (raw[n - 1] == ' ' || raw[n - 1] == '\n' || raw[n - 1] == '\t' || raw[n - 1] == '\r')) {
        --n;
    }
    if (n - start < 16 || n - start > HM_MAX_KEY) {
        return fail("--key-file: the key must be 16 to 256 bytes: ", path);
    }
    memcpy(k->key, raw + start, n - start);
    k->key_n = n - start;
    return 0;
}

int main(int argc, char **argv)
{
    const char *device = NULL;
    const char *log_path = NULL;
    const char *state_path = NULL;
    const char *key_path = NULL;
    int realtime = 0, hold_force = 0, mode = HM_COMP_FORCE_DOB;
    double duration_s = HM_RT_PROCEDURE_TIMEOUT_S;
    char scheduler[160] = "not requested";
    char memory_lock[160] = "not requested";
    static link_t l;
    static hm_params p;
    static hm_state s, scratch;
    hm_inputs in;
    hm_outputs out;
    struct sockaddr_in address;
    const hm_params *chosen;
    const int64_t period = HM_RT_PERIOD_NS;
    const int64_t margin = (int64_t)(HM_RT_LATE_MARGIN * (double)HM_RT_PERIOD_NS);
    const int64_t wait = (int64_t)(0.9 * (double)HM_RT_PERIOD_NS);
    const int64_t answer = (int64_t)(HM_RT_ANSWER_TIMEOUT_S * 1e9);
    const int64_t silence = (int64_t)(HM_RT_SILENCE_TIMEOUT_S * 1e9);
    int64_t start, give_up, deadline, wake, previous_wake, last_fresh, stop_at, end_at = -1;
    long seq = 0, samples = 0, missed = 0, overruns = 0, n_jitter = 0, n_events = 0, rows = 0;
    int window = 0, best = 0, fresh = 1, ending = 0, previous_step = -1, previous_mode = -1, gone = 0;
    int64_t previous_alarms = 0;
    uint8_t in_time[SYNC_SAMPLES];
    double last_time_ns, command = 0.0, jitter[3], compute[3];
    int i;

    for (i = 1; i < argc; ++i) {
        const char *a = argv[i];
        const char *value = i + 1 < argc ? argv[i + 1] : NULL;
        if (strcmp(a, "--realtime") == 0) {
            realtime = 1;
        } else if (strcmp(a, "--hold-force") == 0) {
            hold_force = 1;
        } else if (value == NULL) {
            return fail("missing a value after ", a);
        } else if (strcmp(a, "--device") == 0) {
            device = argv[++i];
        } else if (strcmp(a, "--duration") == 0) {
            char *end = NULL;
            duration_s = strtod(argv[++i], &end);
            if (*end != '\0' || !(duration_s > 0.0) || duration_s * 1000.0 > MAX_PERIODS - 20000) {
                return fail("--duration: a number of seconds, more than 0 and at most 900: ", argv[i]);
            }
        } else if (strcmp(a, "--mode") == 0) {
            mode = atoi(argv[++i]);
        } else if (strcmp(a, "--log") == 0) {
            log_path = argv[++i];
        } else if (strcmp(a, "--state") == 0) {
            state_path = argv[++i];
        } else if (strcmp(a, "--key-file") == 0) {
            key_path = argv[++i];
        } else {
            return fail("unknown option ", a);
        }
    }
    if (device == NULL || strncmp(device, "udp://", 6) != 0) {
        return fail("usage: hm_rt --device udp://HOST:PORT [--realtime] [--duration S] [--mode M] "
                    "[--hold-force] [--key-file FILE] [--log FILE] [--state FILE]", "");
    }
    chosen = hm_params_for_mode(mode);
    if (chosen == NULL) {
        return fail("--mode: not an exported mode (HM_COMP_* number)", "");
    }
    memcpy(&p, chosen, sizeof p);
    p.v[HM_P_PROCEDURE_HOLD_FORCE] = hold_force ? 1.0 : 0.0;
    if (hold_force) {
        /* as runtime.loop.held_config: the whole-run limit covers the hold and its retract (a
         * hold of 60 s is not a procedure that failed to finish in 30 s) */
        double longest = floor((duration_s + HM_RT_END_TIMEOUT_S) / ((double)HM_RT_PERIOD_NS * 1e-9) + 0.5);
        if (longest > p.v[HM_P_PROCEDURE_TIMEOUT]) {
            p.v[HM_P_PROCEDURE_TIMEOUT] = longest;
        }
    }
    memset(&address, 0, sizeof address);
    address.sin_family = AF_INET;
    {
        char host[64];
        const char *colon = strrchr(device + 6, ':');
        size_t host_n = colon != NULL ? (size_t)(colon - (device + 6)) : 0;
        if (colon == NULL || host_n == 0 || host_n >= sizeof host) {
            return fail("--device: expected udp://HOST:PORT, got ", device);
        }
        memcpy(host, device + 6, host_n);
        host[host_n] = '\0';
        address.sin_port = htons((uint16_t)atoi(colon + 1));
        if (inet_pton(AF_INET, host, &address.sin_addr) != 1) {
            return fail("--device: HOST must be an IPv4 address: ", device);
        }
    }
    if (key_path != NULL && read_key(key_path, &l.keys) != 0) {
        return 2;
    }
    l.fd = socket(AF_INET, SOCK_DGRAM, 0);
    if (l.fd < 0 || connect(l.fd, (struct sockaddr *)&address, sizeof address) != 0) {
        return fail("--device: cannot reach ", device);
    }
    l.last_seq = -1;
    signal(SIGINT, on_signal);
    signal(SIGTERM, on_signal);
    if (pair(&l, 0) != 0) {
        return 2;
    }
    if (realtime) {
        struct sched_param sp;
        sp.sched_priority = 50;
        if (sched_setscheduler(0, SCHED_FIFO, &sp) == 0) {
            snprintf(scheduler, sizeof scheduler, "SCHED_FIFO priority 50");
        } else {
            snprintf(scheduler, sizeof scheduler, "not granted (%s): normal scheduling", strerror(errno));
        }
        if (mlockall(MCL_CURRENT | MCL_FUTURE) == 0) {
            snprintf(memory_lock, sizeof memory_lock, "all memory locked (mlockall)");
        } else {
            snprintf(memory_lock, sizeof memory_lock, "not granted (%s): memory may page", strerror(errno));
        }
    }
    /* touch every table once, so that no page is first faulted in the loop */
    memset(jitter_ns, 0, sizeof jitter_ns);
    memset(compute_ns, 0, sizeof compute_ns);
    memset(log_rows, 0, sizeof log_rows);
    /* the first exchange: a command with the drive off asks for the first sample */
    send_command(&l, 0, 0, 0.0, HM_RT_CUTTER_IN_TUBE_MM, 0);
    if (!read_sample(&l, now_ns() + answer)) {
        fprintf(stderr, "hm_rt: no sample within %g s of pairing\n", HM_RT_ANSWER_TIMEOUT_S);
        return 2;
    }
    hm_init(&p, &s, l.sample.position_mm);
    hm_init(&p, &scratch, l.sample.position_mm);
    memset(in_time, 0, sizeof in_time);
    start = now_ns();
    give_up = start + answer;
    for (;;) { /* warm-up: half of the last SYNC_SAMPLES answered in time */
        int on_time;
        int64_t remaining;
        ++seq;
        deadline = start + seq * period;
        remaining = deadline - now_ns();
        if (remaining > 0) {
            sleep_until(deadline);
        } else if (remaining < -period) {
            start -= remaining;
            deadline -= remaining;
        }
        send_command(&l, (uint32_t)seq, now_ns() - start, 0.0, HM_RT_CUTTER_IN_TUBE_MM, 0);
        on_time = read_sample(&l, deadline + wait);
        if (on_time) {
            in.position = l.sample.position_mm;
            in.force = l.sample.force_n;
            in.position_valid = 1;
            in.force_valid = 1;
            in.period = (double)period * 1e-9;
            in.cutter = l.sample.cutter_mm;
            in.request = HM_REQUEST_NONE;
            hm_step(&p, &scratch, &in, &out);
        }
        window += on_time - in_time[seq % SYNC_SAMPLES];
        in_time[seq % SYNC_SAMPLES] = (uint8_t)on_time;
        best = window > best ? window : best;
        if (seq >= SYNC_SAMPLES && window >= SYNC_SAMPLES / 2) {
            break;
        }
        if (now_ns() >= give_up) {
            fprintf(stderr, "hm_rt: the device answered at most %d of %d consecutive commands on time in %g s\n",
                    best, SYNC_SAMPLES, HM_RT_ANSWER_TIMEOUT_S);
            return 2;
        }
    }
    l.lost = l.late = l.duplicate = l.bad_checksum = l.rejected = 0;
    last_time_ns = (double)l.sample.time_ns - (double)period;
    last_fresh = start + seq * period;
    wake = last_fresh;
    stop_at = start + (int64_t)(duration_s * 1e9);
    for (;;) {
        int64_t request = HM_REQUEST_NONE;
        int64_t now, compute_start, lateness;
        struct timespec cpu0, cpu1;
        double t_s;
        if (ending == 1) {
            request = HM_REQUEST_RETRACT;
            ending = 2;
        }
        clock_gettime(CLOCK_THREAD_CPUTIME_ID, &cpu0);
        if (fresh) {
            double device_ns = (double)l.sample.time_ns;
            in.position = l.sample.position_mm;
            in.force = l.sample.force_n;
            in.position_valid = (l.sample.flags & HM_SAMPLE_POSITION_VALID) != 0;
            in.force_valid = (l.sample.flags & HM_SAMPLE_FORCE_VALID) != 0;
            in.period = (device_ns - last_time_ns) * 1e-9;
            in.cutter = l.sample.cutter_mm;
            in.request = request;
            hm_step(&p, &s, &in, &out);
            last_time_ns = device_ns;
            last_fresh = wake;
            ++samples;
        } else {
            in.position = NAN;
            in.force = NAN;
            in.position_valid = 0;
            in.force_valid = 0;
            in.period = (double)period * 1e-9;
            in.cutter = 0.0;
            in.request = request;
            hm_step(&p, &s, &in, &out);
            ++missed;
            if (wake - last_fresh > silence) {
                gone = 1;
                break;
            }
        }
        command = out.command;
        clock_gettime(CLOCK_THREAD_CPUTIME_ID, &cpu1);
        compute_start = (int64_t)(cpu1.tv_sec - cpu0.tv_sec) * 1000000000 + (cpu1.tv_nsec - cpu0.tv_nsec);
        t_s = (double)l.sample.time_ns / 1e9;
        lateness = wake - (start + seq * period);
        if (samples + missed - 1 < MAX_PERIODS) {
            double *row = log_rows[samples + missed - 1];
            compute_ns[samples + missed - 1] = (double)compute_start;
            row[0] = t_s;
            row[1] = (double)seq;
            row[2] = fresh ? l.sample.position_mm : NAN;
            row[3] = fresh ? l.sample.force_n : NAN;
            row[4] = fresh ? l.sample.cutter_mm : NAN;
            row[5] = fresh ? (double)l.sample.flags : 0.0;
            row[6] = command;
            row[7] = out.cutter_target;
            row[8] = out.enable;
            row[9] = out.accepted;
            row[10] = out.procedure_step;
            row[11] = out.supervisor_mode;
            row[12] = (double)out.alarms;
            row[13] = out.disturbance_estimate;
            row[14] = (double)lateness * 1e-3;
            row[15] = (double)compute_start * 1e-3;
            rows = samples + missed;
        }
        if ((out.procedure_step != previous_step || out.supervisor_mode != previous_mode ||
             (out.alarms & ~previous_alarms) != 0) &&
            n_events < MAX_EVENTS) {
            events[n_events].t_s = t_s;
            events[n_events].step = out.procedure_step;
            events[n_events].mode = out.supervisor_mode;
            events[n_events].alarms = out.alarms & ~previous_alarms;
            ++n_events;
        }
        previous_step = out.procedure_step;
        previous_mode = out.supervisor_mode;
        previous_alarms = out.alarms;
        now = now_ns();
        if (!hold_force && hm_finished(&s)) {
            if (end_at < 0) {
                end_at = now + 500000000;
            } else if (now >= end_at) {
                break;
            }
        } else if (!hold_force && !ending) {
            end_at = -1; /* not at rest after all: settle afresh, as the batch simulator */
        }
        if ((now >= stop_at || stop_requested) && !ending) {
            ending = 3;
            end_at = now + (int64_t)(HM_RT_END_TIMEOUT_S * 1e9);
            if (hm_in_contact_step(out.procedure_step) || out.supervisor_mode == HM_MODE_ARMED) {
                ending = 1; /* a RETRACT with the next sample */
            }
        }
        if (ending && end_at >= 0 && now >= end_at) {
            break;
        }
        if (ending == 2 || ending == 3) {
            if (out.supervisor_mode == HM_MODE_RETRACT &&
                s.v[HM_S_SUPERVISOR_RETRACT_REFERENCE] <= s.v[HM_S_SUPERVISOR_RETRACT_TARGET]) {
                break;
            }
            if (out.supervisor_mode == HM_MODE_HOLD || out.supervisor_mode == HM_MODE_DISABLE) {
                break;
            }
        }
        ++seq;
        deadline = start + seq * period;
        if (deadline > now_ns()) {
            sleep_until(deadline);
        }
        previous_wake = wake;
        wake = now_ns();
        if (n_jitter < MAX_PERIODS) {
            jitter_ns[n_jitter++] = (double)llabs(wake - deadline);
        }
        if (wake - deadline > margin || wake - previous_wake > period + margin) {
            ++overruns;
        }
        if (wake - deadline > period) {
            start += wake - deadline;
        }
        send_command(&l, (uint32_t)seq, wake - start, command, out.cutter_target, out.enable);
        fresh = read_sample(&l, deadline + wait);
        if (fresh && now_ns() > deadline + margin) {
            ++l.late;
        }
    }
    if (realtime) {
        struct sched_param sp;
        sp.sched_priority = 0;
        (void)sched_setscheduler(0, SCHED_OTHER, &sp);
        (void)munlockall();
    }
    percentiles(jitter_ns, n_jitter, jitter);
    percentiles(compute_ns, rows, compute);
    if (log_path != NULL) {
        FILE *f = fopen(log_path, "wb");
        if (f == NULL || fwrite(log_rows, sizeof log_rows[0], (size_t)rows, f) != (size_t)rows) {
            return fail("--log: cannot write ", log_path);
        }
        fclose(f);
    }
    if (state_path != NULL) {
        FILE *f = fopen(state_path, "w");
        if (f == NULL) {
            return fail("--state: cannot write ", state_path);
        }
        for (i = 0; i < HM_N_STATE; ++i) {
            fprintf(f, "%.17g\n", s.v[i]);
        }
        fclose(f);
    }
    printf("{\"engine\": \"c\", \"samples\": %ld, \"missed\": %ld, \"overruns\": %ld, \"jitter_us\": {\"p50\": ",
           samples, missed, overruns);
    json_number(jitter[0]);
    printf(", \"p99\": ");
    json_number(jitter[1]);
    printf(", \"max\": ");
    json_number(jitter[2]);
    printf("}, \"compute_us\": {\"p50\": ");
    json_number(compute[0]);
    printf(", \"p99\": ");
    json_number(compute[1]);
    printf(", \"max\": ");
    json_number(compute[2]);
    printf("}, \"packets\": {\"lost\": %ld, \"late\": %ld, \"duplicate\": %ld, \"bad_checksum\": %ld, "
           "\"rejected\": %ld}, ",
           l.lost, l.late, l.duplicate, l.bad_checksum, l.rejected);
    printf("\"device_gone\": %s, \"supervisor_mode\": %d, \"procedure_step\": %d, \"log_rows\": %ld, ",
           gone ? "true" : "false", out.supervisor_mode, out.procedure_step, rows);
    printf("\"realtime\": {\"scheduler\": \"%s\", \"memory_lock\": \"%s\"}, \"events\": [", scheduler, memory_lock);
    for (i = 0; i < n_events; ++i) {
        printf("%s{\"t_s\": %.6f, \"step\": %d, \"mode\": %d, \"new_alarms\": %lld}", i ? ", " : "", events[i].t_s,
               events[i].step, events[i].mode, (long long)events[i].alarms);
    }
    printf("]}\n");
    return 0;
}
