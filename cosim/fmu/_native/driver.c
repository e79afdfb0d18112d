/* The C baseline of `cosim bench`: dlopen an FMU's shared library and run the same trial loop as
 * FmuPlant (reset, [setupExperiment,] enterInitializationMode, then per sample set / (exitInit) /
 * get / doStep(t0 + n*h, h)), timing whole trials.  Plain C types, no FMI headers.
 *
 * usage: driver LIB FMI_VERSION TOKEN N T0 H REPEATS VR_IN(comma list) VR_OUT(comma list) U_FILE Y_FILE
 * U_FILE holds N x n_in doubles (row-major); Y_FILE receives N x n_out doubles of the last trial.
 * Prints "best_seconds_per_trial <s>" on success; exits 1 with a message on failure. */
#define _POSIX_C_SOURCE 200809L
#include <dlfcn.h>
#include <stdbool.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

typedef struct {
    void (*logger)(void *, const char *, int, const char *, const char *, ...);
    void *(*allocate)(size_t, size_t);
    void (*free_)(void *);
    void (*step_finished)(void *, int);
    void *env;
} Callbacks2;

static void log2_(void *env, const char *name, int status, const char *cat, const char *msg, ...) {
    (void)env, (void)name, (void)cat;
    if (status > 1) fprintf(stderr, "FMU: %s\n", msg);
}
static void log3_(void *env, int status, const char *cat, const char *msg) {
    (void)env, (void)cat;
    if (status > 1) fprintf(stderr, "FMU: %s\n", msg);
}

static void *sym(void *lib, const char *name) {
    void *f = dlsym(lib, name);
    if (!f) { fprintf(stderr, "missing symbol %s\n", name); exit(1); }
    return f;
}

static size_t parse_list(const char *text, unsigned int *out) {
    size_t n = 0;
    char *copy = strdup(text), *save = NULL;
    for (char *tok = strtok_r(copy, ",", &save); tok; tok = strtok_r(NULL, ",", &save)) out[n++] = (unsigned)strtoul(tok, NULL, 10);
    free(copy);
    return n;
}

static double now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + 1e-9 * ts.tv_nsec;
}

#define CHECK(expr, what) do { if ((expr) > 1) { fprintf(stderr, "%s failed at sample %lld\n", what, (long long)n); return 1; } } while (0)

int main(int argc, char **argv) {
    if (argc != 12) { fprintf(stderr, "usage: driver LIB FMI TOKEN N T0 H REPEATS VR_IN VR_OUT U_FILE Y_FILE\n"); return 2; }
    int version = atoi(argv[2]);
    const char *token = argv[3];
    int64_t N = atoll(argv[4]);
    double t0 = atof(argv[5]), h = atof(argv[6]);
    int repeats = atoi(argv[7]);
    unsigned int vr_in[256], vr_out[256];
    size_t n_in = parse_list(argv[8], vr_in), n_out = parse_list(argv[9], vr_out);
    double *u = malloc(sizeof(double) * N * n_in), *y = malloc(sizeof(double) * N * n_out);
    FILE *fu = fopen(argv[10], "rb");
    if (!fu || fread(u, sizeof(double), N * n_in, fu) != (size_t)(N * n_in)) { fprintf(stderr, "cannot read %s\n", argv[10]); return 1; }
    fclose(fu);
    void *lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib) { fprintf(stderr, "dlopen: %s\n", dlerror()); return 1; }
    double best = 1e300;
    int64_t n = 0;
    if (version == 2) {
        void *(*inst)(const char *, int, const char *, const char *, const Callbacks2 *, int, int) = sym(lib, "fmi2Instantiate");
        int (*setup)(void *, int, double, double, int, double) = sym(lib, "fmi2SetupExperiment");
        int (*enter)(void *) = sym(lib, "fmi2EnterInitializationMode");
        int (*exit_)(void *) = sym(lib, "fmi2ExitInitializationMode");
        int (*reset)(void *) = sym(lib, "fmi2Reset");
        void (*free_)(void *) = sym(lib, "fmi2FreeInstance");
        int (*set)(void *, const unsigned *, size_t, const double *) = sym(lib, "fmi2SetReal");
        int (*get)(void *, const unsigned *, size_t, double *) = sym(lib, "fmi2GetReal");
        int (*step)(void *, double, double, int) = sym(lib, "fmi2DoStep");
        Callbacks2 cb = {log2_, calloc, free, NULL, NULL};
        void *c = inst("driver", 1, token, "", &cb, 0, 0);
        if (!c) { fprintf(stderr, "fmi2Instantiate failed\n"); return 1; }
        for (int k = 0; k < repeats; k++) {
            double start = now();
            if (k > 0) CHECK(reset(c), "fmi2Reset");
            CHECK(setup(c, 0, 0.0, t0, 0, 0.0), "fmi2SetupExperiment");
            CHECK(enter(c), "fmi2EnterInitializationMode");
            for (n = 0; n < N; n++) {
                CHECK(set(c, vr_in, n_in, u + n * n_in), "fmi2SetReal");
                if (n == 0) CHECK(exit_(c), "fmi2ExitInitializationMode");
                CHECK(get(c, vr_out, n_out, y + n * n_out), "fmi2GetReal");
                if (n < N - 1) CHECK(step(c, t0 + (double)n * h, h, 1), "fmi2DoStep");
            }
            double dt = now() - start;
            if (dt < best) best = dt;
        }
        free_(c);
    } else {
        void *(*inst)(const char *, const char *, const char *, bool, bool, bool, bool, const uint32_t *, size_t, void *,
                      void (*)(void *, int, const char *, const char *), void *) = sym(lib, "fmi3InstantiateCoSimulation");
        int (*enter)(void *, bool, double, double, bool, double) = sym(lib, "fmi3EnterInitializationMode");
        int (*exit_)(void *) = sym(lib, "fmi3ExitInitializationMode");
        int (*reset)(void *) = sym(lib, "fmi3Reset");
        void (*free_)(void *) = sym(lib, "fmi3FreeInstance");
        int (*set)(void *, const uint32_t *, size_t, const double *, size_t) = sym(lib, "fmi3SetFloat64");
        int (*get)(void *, const uint32_t *, size_t, double *, size_t) = sym(lib, "fmi3GetFloat64");
        int (*step)(void *, double, double, bool, bool *, bool *, bool *, double *) = sym(lib, "fmi3DoStep");
        void *c = inst("driver", token, "", false, false, false, false, NULL, 0, NULL, log3_, NULL);
        if (!c) { fprintf(stderr, "fmi3InstantiateCoSimulation failed\n"); return 1; }
        bool ev, term, early;
        double last;
        for (int k = 0; k < repeats; k++) {
            double start = now();
            if (k > 0) CHECK(reset(c), "fmi3Reset");
            CHECK(enter(c, false, 0.0, t0, false, 0.0), "fmi3EnterInitializationMode");
            for (n = 0; n < N; n++) {
                CHECK(set(c, vr_in, n_in, u + n * n_in, n_in), "fmi3SetFloat64");
                if (n == 0) CHECK(exit_(c), "fmi3ExitInitializationMode");
                CHECK(get(c, vr_out, n_out, y + n * n_out, n_out), "fmi3GetFloat64");
                if (n < N - 1) CHECK(step(c, t0 + (double)n * h, h, true, &ev, &term, &early, &last), "fmi3DoStep");
            }
            double dt = now() - start;
            if (dt < best) best = dt;
        }
        free_(c);
    }
    FILE *fy = fopen(argv[11], "wb");
    if (!fy || fwrite(y, sizeof(double), N * n_out, fy) != (size_t)(N * n_out)) { fprintf(stderr, "cannot write %s\n", argv[11]); return 1; }
    fclose(fy);
    printf("best_seconds_per_trial %.9g\n", best);
    return 0;
}
