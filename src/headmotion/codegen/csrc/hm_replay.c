/* hm_replay: replay recorded sensor inputs through the exported controller.
 *
 *   hm_replay INPUTS.csv OUT.csv [--mode M] [--position X] [--state FILE]
 *
 * INPUTS.csv has a header line naming the columns of hm_inputs (any order) and one row per
 * control period. OUT.csv gets one row per input row with every field of hm_outputs. The
 * controller starts at rest at --position (mm; default: the first row's position) with the
 * parameter set of --mode (HM_COMP_* number; default: the first one exported). --state writes
 * the final state vector, one value per line. Doubles are written with 17 significant digits,
 * so they read back bit for bit. Exit 2 on a usage or input error, with one line on stderr.
 * Part of headmotion's export-c harnesses: hand-written, not generated, and no allocation. */
#include "headmotion_controller.h"

#include <errno.h>
#include <inttypes.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define MAX_LINE 4096
#define MAX_COLUMNS 32

enum { N_INPUTS = 0
#define HM_COUNT(type, name) +1
    HM_INPUT_FIELDS(HM_COUNT)
#undef HM_COUNT
};

static const char *const input_names[] = {
#define HM_NAME(type, name) #name,
    HM_INPUT_FIELDS(HM_NAME)
#undef HM_NAME
};

static int fail(const char *what, const char *detail)
{
    fprintf(stderr, "hm_replay: %s%s\n", what, detail);
    return 2;
}

static void set_input(hm_inputs *in, int field, double value)
{
    int at = 0;
#define HM_SET(type, name) \
    if (at++ == field) {   \
        in->name = (type)value; \
    }
    HM_INPUT_FIELDS(HM_SET)
#undef HM_SET
}

static void write_header(FILE *out)
{
    const char *sep = "";
#define HM_HEAD(type, name) \
    fprintf(out, "%s%s", sep, #name); \
    sep = ",";
    HM_OUTPUT_FIELDS(HM_HEAD)
#undef HM_HEAD
    fputc('\n', out);
}

static void write_double(FILE *out, const char *sep, double value) { fprintf(out, "%s%.17g", sep, value); }
static void write_int(FILE *out, const char *sep, int64_t value) { fprintf(out, "%s%" PRId64, sep, value); }

static void write_row(FILE *out, const hm_outputs *o)
{
    const char *sep = "";
#define HM_ROW(type, name)                                         \
    if ((type)0.5 != 0) {                                          \
        write_double(out, sep, (double)o->name);                   \
    } else {                                                       \
        write_int(out, sep, (int64_t)o->name);                     \
    }                                                              \
    sep = ",";
    HM_OUTPUT_FIELDS(HM_ROW)
#undef HM_ROW
    fputc('\n', out);
}

/* split `line` at commas in place; returns the number of fields */
static int split(char *line, char **fields)
{
    int n = 0;
    char *at = line;
    while (n < MAX_COLUMNS) {
        fields[n++] = at;
        at = strchr(at, ',');
        if (at == NULL) {
            break;
        }
        *at++ = '\0';
    }
    return n;
}

static void chomp(char *line)
{
    size_t n = strlen(line);
    while (n > 0 && (line[n - 1] == '\n' || line[n - 1] == '\r')) {
        line[--n] = '\0';
    }
}

int main(int argc, char **argv)
{
    static char line[MAX_LINE];
    char *fields[MAX_COLUMNS];
    int column_of[N_INPUTS];
    const char *state_path = NULL;
    int mode = -1;
    int have_position = 0;
    double position = 0.0;
    int i;
    int rows = 0;
    FILE *in;
    FILE *out;
    const hm_params *params = NULL;
    hm_state state;
    hm_inputs inputs;
    hm_outputs outputs;
    long first_row;

    if (argc < 3) {
        return fail("usage: hm_replay INPUTS.csv OUT.csv [--mode M] [--position X] [--state FILE]", "");
    }
    for (i = 3; i < argc; i += 2) {
        char *end = NULL;
        if (i + 1 >= argc) {
            return fail("missing a value after ", argv[i]);
        }
        if (strcmp(argv[i], "--mode") == 0) {
            mode = (int)strtol(argv[i + 1], &end, 10);
            if (*end != '\0' || hm_params_for_mode(mode) == NULL) {
                return fail("--mode: not an exported mode number (HM_COMP_*): ", argv[i + 1]);
            }
        } else if (strcmp(argv[i], "--position") == 0) {
            position = strtod(argv[i + 1], &end);
            if (*end != '\0') {
                return fail("--position: not a number: ", argv[i + 1]);
            }
            have_position = 1;
        } else if (strcmp(argv[i], "--state") == 0) {
            state_path = argv[i + 1];
        } else {
            return fail("unknown option ", argv[i]);
        }
    }
    for (i = 0; mode < 0 && i < 64; ++i) {
        if (hm_params_for_mode(i) != NULL) {
            mode = i;
        }
    }
    params = hm_params_for_mode(mode);
    in = fopen(argv[1], "r");
    if (in == NULL) {
        return fail("cannot read ", argv[1]);
    }
    if (fgets(line, sizeof line, in) == NULL) {
        fclose(in);
        return fail("empty input file ", argv[1]);
    }
    chomp(line);
    {
        int n = split(line, fields);
        int f;
        for (f = 0; f < N_INPUTS; ++f) {
            int c;
            column_of[f] = -1;
            for (c = 0; c < n; ++c) {
                if (strcmp(fields[c], input_names[f]) == 0) {
                    column_of[f] = c;
                }
            }
            if (column_of[f] < 0) {
                fclose(in);
                return fail("the header has no column ", input_names[f]);
            }
        }
    }
    out = fopen(argv[2], "w");
    if (out == NULL) {
        fclose(in);
        return fail("cannot write ", argv[2]);
    }
    write_header(out);
    first_row = 1;
    memset(&inputs, 0, sizeof inputs);
    while (fgets(line, sizeof line, in) != NULL) {
        int n;
        int f;
        chomp(line);
        if (line[0] == '\0') {
            continue;
        }
        n = split(line, fields);
        for (f = 0; f < N_INPUTS; ++f) {
            char *end = NULL;
            double value;
            if (column_of[f] >= n) {
                fprintf(stderr, "hm_replay: %s: row %d has no %s\n", argv[1], rows + 2, input_names[f]);
                fclose(in);
                fclose(out);
                return 2;
            }
            errno = 0;
            value = strtod(fields[column_of[f]], &end);
            if (end == fields[column_of[f]] || *end != '\0') {
                fprintf(stderr, "hm_replay: %s: row %d: %s = '%s' is not a number\n", argv[1], rows + 2,
                        input_names[f], fields[column_of[f]]);
                fclose(in);
                fclose(out);
                return 2;
            }
            set_input(&inputs, f, value);
        }
        if (first_row) {
            hm_init(params, &state, have_position ? position : inputs.position);
            first_row = 0;
        }
        hm_step(params, &state, &inputs, &outputs);
        write_row(out, &outputs);
        ++rows;
    }
    fclose(in);
    if (fclose(out) != 0) {
        return fail("cannot finish writing ", argv[2]);
    }
    if (state_path != NULL) {
        FILE *s = fopen(state_path, "w");
        if (s == NULL) {
            return fail("cannot write ", state_path);
        }
        if (first_row) {
            hm_init(params, &state, position);
        }
        for (i = 0; i < HM_N_STATE; ++i) {
            fprintf(s, "%.17g\n", state.v[i]);
        }
        fclose(s);
    }
    return 0;
}
