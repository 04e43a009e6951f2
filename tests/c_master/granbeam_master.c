/* A small FMI 2.0 co-simulation master in C for the native granbeam FMU (tests/test_fmu_native.py,
 * benchmarks/bench_fmu.py): it loads the FMU's shared library with dlopen, as OMSimulator,
 * Simulink or Dymola do, so no Python is in its process.
 *
 *   granbeam_master run   LIB GUID STEPS DT F0 [MODES]  outputs after each step, F_d = F0 sin(2 pi 350 t)
 *   granbeam_master check LIB GUID                      life-cycle checks, one "PASS name" line each
 *   granbeam_master bench LIB GUID STEPS DT [MODES]     wall and CPU time of instantiate..first step and of the run
 *   granbeam_master cycles LIB GUID COUNT               COUNT instantiate/initialize/step/free cycles,
 *                                                       RSS after the first 100 and at the end
 *
 * Value references are those of beam_model.h (the FMU's sources/), the interface's table.
 * Exit status 0 when every check passed.
 */
#define _POSIX_C_SOURCE 200809L
#include <dlfcn.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

#include "fmi2Functions.h"
#include "beam_model.h"

#define FREQUENCY 350.0  /* Hz */
#define TWO_PI 6.283185307179586

typedef struct api {
    void *library;
    fmi2InstantiateTYPE *instantiate;
    fmi2FreeInstanceTYPE *free_instance;
    fmi2SetupExperimentTYPE *setup_experiment;
    fmi2EnterInitializationModeTYPE *enter_initialization;
    fmi2ExitInitializationModeTYPE *exit_initialization;
    fmi2TerminateTYPE *terminate;
    fmi2ResetTYPE *reset;
    fmi2SetRealTYPE *set_real;
    fmi2GetRealTYPE *get_real;
    fmi2SetIntegerTYPE *set_integer;
    fmi2GetIntegerTYPE *get_integer;
    fmi2GetBooleanTYPE *get_boolean;
    fmi2DoStepTYPE *do_step;
    fmi2GetFMUstateTYPE *get_state;
    fmi2SetFMUstateTYPE *set_state;
    fmi2FreeFMUstateTYPE *free_state;
    fmi2SerializedFMUstateSizeTYPE *serialized_size;
    fmi2SerializeFMUstateTYPE *serialize;
    fmi2DeSerializeFMUstateTYPE *deserialize;
    fmi2GetBooleanStatusTYPE *get_boolean_status;
} api;

static const fmi2ValueReference OUTPUTS[] = {
    GB_VR_MIDSPAN_DEFLECTION, GB_VR_MIDSPAN_VELOCITY, GB_VR_MODAL_DISPLACEMENT,
    GB_VR_STRAIN_1, GB_VR_STRAIN_2, GB_VR_STRAIN_3, GB_VR_BEAD_FORCE};
#define N_OUTPUTS (sizeof OUTPUTS / sizeof OUTPUTS[0])

static int failures = 0;
static fmi2Status last_status = fmi2OK;
static char last_message[1024] = "";
static int quiet = 0;

static void logger(fmi2ComponentEnvironment environment, fmi2String instance, fmi2Status status,
                   fmi2String category, fmi2String message, ...) {
    va_list args;
    (void)environment;
    va_start(args, message);
    vsnprintf(last_message, sizeof last_message, message, args);
    va_end(args);
    last_status = status;
    if (!quiet) {
        fprintf(stderr, "[%s %d %s] %s\n", instance, (int)status, category, last_message);
    }
}

static const fmi2CallbackFunctions CALLBACKS = {logger, calloc, free, NULL, NULL};

static void *symbol(void *library, const char *name) {
    void *f = dlsym(library, name);
    if (f == NULL) {
        fprintf(stderr, "missing symbol %s\n", name);
        exit(3);
    }
    return f;
}

static api load(const char *path) {
    api a;
    a.library = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (a.library == NULL) {
        fprintf(stderr, "dlopen %s: %s\n", path, dlerror());
        exit(3);
    }
    /* POSIX: a function pointer through void* (dlsym's documented use) */
#define LOAD(field, name) *(void **)(&a.field) = symbol(a.library, name)
    LOAD(instantiate, "fmi2Instantiate");
    LOAD(free_instance, "fmi2FreeInstance");
    LOAD(setup_experiment, "fmi2SetupExperiment");
    LOAD(enter_initialization, "fmi2EnterInitializationMode");
    LOAD(exit_initialization, "fmi2ExitInitializationMode");
    LOAD(terminate, "fmi2Terminate");
    LOAD(reset, "fmi2Reset");
    LOAD(set_real, "fmi2SetReal");
    LOAD(get_real, "fmi2GetReal");
    LOAD(set_integer, "fmi2SetInteger");
    LOAD(get_integer, "fmi2GetInteger");
    LOAD(get_boolean, "fmi2GetBoolean");
    LOAD(do_step, "fmi2DoStep");
    LOAD(get_state, "fmi2GetFMUstate");
    LOAD(set_state, "fmi2SetFMUstate");
    LOAD(free_state, "fmi2FreeFMUstate");
    LOAD(serialized_size, "fmi2SerializedFMUstateSize");
    LOAD(serialize, "fmi2SerializeFMUstate");
    LOAD(deserialize, "fmi2DeSerializeFMUstate");
    LOAD(get_boolean_status, "fmi2GetBooleanStatus");
#undef LOAD
    return a;
}

static void expect(int condition, const char *name) {
    if (condition) {
        printf("PASS %s\n", name);
    } else {
        printf("FAIL %s (last message: %s)\n", name, last_message);
        failures++;
    }
}

static double clock_s(clockid_t clock) {
    struct timespec t;
    clock_gettime(clock, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

static double now(void) { return clock_s(CLOCK_MONOTONIC); }

static double cpu_now(void) { return clock_s(CLOCK_PROCESS_CPUTIME_ID); }

/* Instantiate, set modes, initialize. */
static fmi2Component start(const api *a, const char *name, const char *guid, int modes) {
    fmi2ValueReference vr = GB_VR_MODES, source = GB_VR_SOURCE_F0;
    fmi2Integer value = modes;
    fmi2Real off = 0.0; /* this master drives through F_d alone: the internal source (2 N by default) off */
    fmi2Component c = a->instantiate(name, fmi2CoSimulation, guid, "file:///nonexistent", &CALLBACKS,
                                     fmi2False, fmi2False);
    if (c == NULL) {
        fprintf(stderr, "fmi2Instantiate failed: %s\n", last_message);
        exit(3);
    }
    if (a->setup_experiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0) != fmi2OK
        || a->enter_initialization(c) != fmi2OK || a->set_integer(c, &vr, 1, &value) != fmi2OK
        || a->set_real(c, &source, 1, &off) != fmi2OK || a->exit_initialization(c) != fmi2OK) {
        fprintf(stderr, "initialization failed: %s\n", last_message);
        exit(3);
    }
    return c;
}

static fmi2Status step(const api *a, fmi2Component c, double t, double dt, double force) {
    fmi2ValueReference vr = GB_VR_F_D;
    if (a->set_real(c, &vr, 1, &force) != fmi2OK) {
        return fmi2Error;
    }
    return a->do_step(c, t, dt, fmi2True);
}

static double drive(double amplitude, double t) { return amplitude * sin(TWO_PI * FREQUENCY * t); }

static int run(const api *a, const char *guid, long steps, double dt, double amplitude, int modes) {
    double values[N_OUTPUTS];
    fmi2Component c = start(a, "run", guid, modes);
    long k;
    size_t i;
    for (k = 0; k < steps; k++) {
        fmi2Status status = step(a, c, k * dt, dt, drive(amplitude, k * dt));
        if (status != fmi2OK) {
            printf("stopped %ld %d\n", k, (int)status);
            break;
        }
        a->get_real(c, OUTPUTS, N_OUTPUTS, values);
        for (i = 0; i < N_OUTPUTS; i++) {
            printf(i ? " %.17g" : "%.17g", values[i]);
        }
        printf("\n");
    }
    a->terminate(c);
    a->free_instance(c);
    return 0;
}

static int same(const double *x, const double *y) { return memcmp(x, y, N_OUTPUTS * sizeof *x) == 0; }

static int check(const api *a, const char *guid) {
    const double dt = 5e-5;
    double first[N_OUTPUTS], again[N_OUTPUTS], thawed[N_OUTPUTS], other[N_OUTPUTS], value;
    fmi2ValueReference vr;
    fmi2FMUstate saved = NULL, restored = NULL;
    fmi2Component b, c = a->instantiate("early", fmi2CoSimulation, guid, "", &CALLBACKS, fmi2False, fmi2False);
    fmi2Byte *bytes;
    size_t size = 0;
    int k, escaped = 0, terminated = 0;

    expect(a->instantiate("bad", fmi2CoSimulation, "{not-this-fmu}", "", &CALLBACKS, fmi2False, fmi2False) == NULL,
           "a wrong GUID is refused");
    expect(a->do_step(c, 0.0, dt, fmi2True) == fmi2Error, "doStep before initialization is fmi2Error");
    expect(a->exit_initialization(c) == fmi2Error, "exitInitializationMode before enter is fmi2Error");
    a->free_instance(c);  /* freed from the instantiated state */

    c = start(a, "a", guid, 1);
    vr = GB_VR_LOAD_ORDER;
    value = 2.5;
    expect(a->set_real(c, &vr, 1, &value) == fmi2Error && strstr(last_message, "load.order") != NULL,
           "a fixed parameter after initialization is fmi2Error, named");
    a->free_instance(c);  /* freed from the error state */
    c = start(a, "a", guid, 1);
    vr = GB_VR_F_D;
    value = NAN;
    expect(a->set_real(c, &vr, 1, &value) == fmi2Error && strstr(last_message, "F_d") != NULL,
           "a NaN input is fmi2Error, named");
    a->free_instance(c);
    c = start(a, "a", guid, 1);
    expect(a->do_step(c, 0.0, 1e-9, fmi2True) == fmi2Discard, "a step below solver.min_step is fmi2Discard");
    a->free_instance(c);
    c = start(a, "a", guid, 1);
    b = start(a, "b", guid, 1);

    for (k = 0; k < 5; k++) {
        step(a, c, k * dt, dt, drive(2.0, k * dt));
        step(a, b, k * dt, dt, 0.0);
    }
    a->get_real(b, OUTPUTS, N_OUTPUTS, other);
    expect(other[0] == 0.0, "an instance at rest stays at rest beside a driven one");
    expect(a->get_state(c, &saved) == fmi2OK, "fmi2GetFMUstate");
    step(a, c, 5 * dt, dt, 1.0);
    a->get_real(c, OUTPUTS, N_OUTPUTS, first);
    expect(a->set_state(c, saved) == fmi2OK, "fmi2SetFMUstate");
    step(a, c, 5 * dt, dt, 1.0);
    a->get_real(c, OUTPUTS, N_OUTPUTS, again);
    expect(first[0] != 0.0 && same(first, again), "a rolled-back step is redone bit for bit");

    expect(a->serialized_size(c, saved, &size) == fmi2OK && size > 0, "fmi2SerializedFMUstateSize");
    bytes = (fmi2Byte *)malloc(size);
    expect(a->serialize(c, saved, bytes, size) == fmi2OK, "fmi2SerializeFMUstate");
    expect(a->deserialize(b, bytes, size, &restored) == fmi2OK, "fmi2DeSerializeFMUstate in another instance");
    expect(a->set_state(b, restored) == fmi2OK, "the deserialized state sets in the other instance");
    step(a, b, 5 * dt, dt, 1.0);
    a->get_real(b, OUTPUTS, N_OUTPUTS, thawed);
    expect(same(first, thawed), "the other instance redoes the step bit for bit");
    bytes[size / 2] ^= 0x5a;
    expect(a->deserialize(b, bytes, size, &restored) == fmi2Error, "damaged state bytes are fmi2Error");
    expect(a->do_step(b, 6 * dt, dt, fmi2True) == fmi2Error, "after fmi2Error the instance is in the error state");
    expect(a->set_state(b, restored) == fmi2OK, "the state the failed deserialization left untouched restores");
    step(a, b, 5 * dt, dt, 1.0);
    a->get_real(b, OUTPUTS, N_OUTPUTS, thawed);
    expect(same(first, thawed), "and redoes the step bit for bit");
    free(bytes);
    a->free_state(c, &saved);
    a->free_state(b, &restored);

    /* a force far past the saddle: the beam escapes, fmi2Discard, then the run is stopped */
    for (k = 0; k < 400 && !escaped; k++) {
        fmi2Status status = step(a, b, (6 + k) * dt, dt, 50.0);
        if (status == fmi2Discard) {
            escaped = 1;
        }
    }
    vr = GB_VR_ESCAPED;
    {
        fmi2Boolean flag = fmi2False;
        a->get_boolean(b, &vr, 1, &flag);
        expect(escaped && flag, "an escape ends doStep with fmi2Discard and sets escaped");
    }
    {
        fmi2Boolean flag = fmi2False;
        a->get_boolean_status(b, fmi2Terminated, &flag);
        terminated = flag;
    }
    expect(terminated, "fmi2GetBooleanStatus(fmi2Terminated) after the escape");
    expect(a->do_step(b, 1.0, dt, fmi2True) == fmi2Error, "doStep after the escape is fmi2Error (step failed)");
    expect(a->reset(b) == fmi2OK, "fmi2Reset after the escape");
    a->free_instance(b);
    {  /* three coupled modes: the same life cycle */
        fmi2Component m = start(a, "modes", guid, 3);
        fmi2FMUstate at = NULL;
        for (k = 0; k < 5; k++) {
            step(a, m, k * dt, dt, drive(2.0, k * dt));
        }
        a->get_state(m, &at);
        step(a, m, 5 * dt, dt, 1.0);
        a->get_real(m, OUTPUTS, N_OUTPUTS, first);
        a->set_state(m, at);
        step(a, m, 5 * dt, dt, 1.0);
        a->get_real(m, OUTPUTS, N_OUTPUTS, again);
        expect(first[0] != 0.0 && same(first, again), "three modes: a rolled-back step is redone bit for bit");
        a->free_state(m, &at);
        a->free_instance(m);  /* freed without terminate */
    }
    expect(a->terminate(c) == fmi2OK, "fmi2Terminate");
    expect(a->do_step(c, 0.0, dt, fmi2True) == fmi2Error, "doStep after terminate is fmi2Error");
    a->free_instance(c);
    printf("%d failed\n", failures);
    return failures == 0 ? 0 : 1;
}

static int bench(const api *a, const char *guid, long steps, double dt, int modes) {
    double t0 = now(), c0 = cpu_now(), t1, t2, c1, c2, values[N_OUTPUTS];
    fmi2Component c = start(a, "bench", guid, modes);
    long k;
    step(a, c, 0.0, dt, drive(2.0, 0.0));
    t1 = now();
    c1 = cpu_now();
    for (k = 1; k < steps; k++) {
        if (step(a, c, k * dt, dt, drive(2.0, k * dt)) != fmi2OK) {
            fprintf(stderr, "step %ld failed: %s\n", k, last_message);
            return 1;
        }
        a->get_real(c, OUTPUTS, N_OUTPUTS, values);
    }
    t2 = now();
    c2 = cpu_now();
    printf("instantiate_to_first_step_s %.9g\ninstantiate_to_first_step_cpu_s %.9g\nrun_s %.9g\nrun_cpu_s %.9g\n"
           "steps %ld\nlast_midspan %.17g\n", t1 - t0, c1 - c0, t2 - t1, c2 - c1, steps - 1, values[0]);
    a->terminate(c);
    a->free_instance(c);
    return 0;
}

/* Resident set size of this process (KiB), from /proc/self/statm; -1 where there is none. */
static long rss_kib(void) {
    long size = 0, resident = -1;
    FILE *f = fopen("/proc/self/statm", "r");
    if (f == NULL) {
        return -1;
    }
    if (fscanf(f, "%ld %ld", &size, &resident) != 2) {
        resident = -1;
    }
    fclose(f);
    return resident < 0 ? -1 : resident * (sysconf(_SC_PAGESIZE) / 1024);
}

static int cycles(const api *a, const char *guid, long count) {
    long k;
    for (k = 0; k < count; k++) {
        if (k == 100) {
            printf("rss_warm_kib %ld\n", rss_kib());
        }
        fmi2Component c = start(a, "cycle", guid, 1 + (int)(k % 3));
        fmi2FMUstate state = NULL;
        step(a, c, 0.0, 5e-5, 1.0);
        a->get_state(c, &state);
        a->free_state(c, &state);
        a->terminate(c);
        a->free_instance(c);
    }
    printf("rss_after_kib %ld\n%ld cycles\n", rss_kib(), count);
    return 0;
}

int main(int argc, char **argv) {
    api a;
    int status = 2;
    if (argc < 4) {
        fprintf(stderr, "usage: %s run|check|bench|cycles LIB GUID ...\n", argv[0]);
        return 2;
    }
    a = load(argv[2]);
    if (strcmp(argv[1], "run") == 0 && argc >= 7) {
        status = run(&a, argv[3], atol(argv[4]), atof(argv[5]), atof(argv[6]), argc > 7 ? atoi(argv[7]) : 1);
    } else if (strcmp(argv[1], "check") == 0) {
        quiet = 1;
        status = check(&a, argv[3]);
    } else if (strcmp(argv[1], "bench") == 0 && argc >= 6) {
        status = bench(&a, argv[3], atol(argv[4]), atof(argv[5]), argc > 6 ? atoi(argv[6]) : 1);
    } else if (strcmp(argv[1], "cycles") == 0 && argc >= 5) {
        quiet = 1;
        status = cycles(&a, argv[3], atol(argv[4]));
    } else {
        fprintf(stderr, "usage: %s run|check|bench|cycles LIB GUID ...\n", argv[0]);
    }
    dlclose(a.library);
    return status;
}
