/* hm_bench: time hm_step on recorded inputs, one call at a time.
 *
 *   hm_bench INPUTS.csv TIMES.bin --mode M --position X [--repeats R]
 *
 * Reads INPUTS.csv (as hm_replay does) into a fixed table first, then runs the whole sequence
 * R times (default 3) from hm_init, timing every hm_step with CLOCK_MONOTONIC; TIMES.bin gets
 * the last repeat's durations, one int64 of nanoseconds per step, and stdout one line: the
 * clock's own cost (the median of back-to-back reads, ns), to be read beside the times.
 * No allocation; part of headmotion's export-c harnesses (benchmarks/cstep.py). */
#define _POSIX_C_SOURCE 200112L
#include "headmotion_controller.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#define MAX_ROWS 200000
#define MAX_LINE 4096

static hm_inputs table[MAX_ROWS];
static int64_t elapsed[MAX_ROWS];

static const char *const input_names[] = {
#define HM_NAME(type, name) #name,
    HM_INPUT_FIELDS(HM_NAME)
#undef HM_NAME
};

enum { N_INPUTS = (int)(sizeof input_names / sizeof input_names[0]) };

static void set_input(hm_inputs *in, int field, double value)
{
    int at = 0;
#define HM_SET(type, name)      \
    if (at == field) {          \
        in->name = (type)value; \
    }                           \
    ++at;
    HM_INPUT_FIELDS(HM_SET)
#undef HM_SET
}

static int64_t now_ns(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (int64_t)t.tv_sec * 1000000000 + (int64_t)t.tv_nsec;
}

static int compare(const void *a, const void *b)
{
    const int64_t x = *(const int64_t *)a;
    const int64_t y = *(const int64_t *)b;
    return (x > y) - (x < y);
}

int main(int argc, char **argv)
{
    static char line[MAX_LINE];
    static int64_t clock_cost[1001];
    int column_of[N_INPUTS];
    int mode = -1;
    int repeats = 3;
    double position = 0.0;
    int rows = 0;
    int i;
    int r;
    FILE *in;
    FILE *out;
    const hm_params *params;
    hm_state state;
    hm_outputs outputs;
    volatile double sink = 0.0;

    for (i = 3; i + 1 < argc; i += 2) {
        if (strcmp(argv[i], "--mode") == 0) {
            mode = atoi(argv[i + 1]);
        } else if (strcmp(argv[i], "--position") == 0) {
            position = strtod(argv[i + 1], NULL);
        } else if (strcmp(argv[i], "--repeats") == 0) {
            repeats = atoi(argv[i + 1]);
        }
    }
    params = hm_params_for_mode(mode);
    if (argc < 3 || params == NULL || repeats < 1) {
        fprintf(stderr, "usage: hm_bench INPUTS.csv TIMES.bin --mode M --position X [--repeats R]\n");
        return 2;
    }
    in = fopen(argv[1], "r");
    if (in == NULL || fgets(line, sizeof line, in) == NULL) {
        fprintf(stderr, "hm_bench: cannot read %s\n", argv[1]);
        return 2;
    }
    {
        int f;
        for (f = 0; f < N_INPUTS; ++f) {
            int c = 0;
            const char *at = line;
            column_of[f] = -1;
            while (at != NULL) {
                size_t n = strlen(input_names[f]);
                if (strncmp(at, input_names[f], n) == 0 && (at[n] == ',' || at[n] == '\n' || at[n] == '\r' || at[n] == '\0')) {
                    column_of[f] = c;
                }
                at = strchr(at, ',');
                if (at != NULL) {
                    ++at;
                    ++c;
                }
            }
            if (column_of[f] < 0) {
                fprintf(stderr, "hm_bench: no column %s\n", input_names[f]);
                return 2;
            }
        }
    }
    while (rows < MAX_ROWS && fgets(line, sizeof line, in) != NULL) {
        char *at = line;
        int c = 0;
        double values[64];
        while (at != NULL && c < 64) {
            values[c++] = strtod(at, NULL);
            at = strchr(at, ',');
            if (at != NULL) {
                ++at;
            }
        }
        for (i = 0; i < N_INPUTS; ++i) {
            set_input(&table[rows], i, values[column_of[i]]);
        }
        ++rows;
    }
    fclose(in);
    for (i = 0; i < 1001; ++i) {
        int64_t a = now_ns();
        clock_cost[i] = now_ns() - a;
    }
    qsort(clock_cost, 1001, sizeof clock_cost[0], compare);
    for (r = 0; r < repeats; ++r) {
        hm_init(params, &state, position);
        for (i = 0; i < rows; ++i) {
            int64_t start = now_ns();
            hm_step(params, &state, &table[i], &outputs);
            elapsed[i] = now_ns() - start;
            sink += outputs.command;
        }
    }
    out = fopen(argv[2], "wb");
    if (out == NULL || fwrite(elapsed, sizeof elapsed[0], (size_t)rows, out) != (size_t)rows) {
        fprintf(stderr, "hm_bench: cannot write %s\n", argv[2]);
        return 2;
    }
    fclose(out);
    printf("%lld\n", (long long)clock_cost[500]);
    return sink != sink ? 0 : 0;
}
