/* An FMI 3.0 co-simulation master in C for the native granbeam FMU (`granbeam fmu build --fmi 3`;
 * tests/test_fmu_fmi3.py): it loads the FMU's library with dlopen, as a tool does, and
 *
 *   fmi3_master run     LIB TOKEN STEPS DT F0 [MODES]  outputs after each step, F_d = F0 sin(2 pi 350 t)
 *   fmi3_master bench   LIB TOKEN STEPS DT [MODES]     wall and CPU time of instantiate..first step and of
 *                                                      the run (benchmarks/bench_fmu.py)
 *   fmi3_master hostile LIB TOKEN                      every call in every state against the state
 *                                                      machine, hostile calls, escape and early return:
 *                                                      one "PASS name" / "FAIL name" line each
 *
 * Built with the FMU's sources/ headers; run plainly, under ASan/UBSan and under valgrind by
 * the tests. Exit status 0 when every check passed.
 */
#define _POSIX_C_SOURCE 200809L
#include <dlfcn.h>
#include <time.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"
#include "beam_model.h"

#define DT 5e-5
#define VR_TIME GB_VR_COUNT

static int failures = 0;
static char last_message[1024] = "";
static const char *token;

static void logger(fmi3InstanceEnvironment environment, fmi3Status status, fmi3String category,
                   fmi3String message) {
    (void)environment; (void)status; (void)category;
    snprintf(last_message, sizeof last_message, "%s", message);
}

static void expect(int condition, const char *format, ...) {
    char name[512];
    va_list args;
    va_start(args, format);
    vsnprintf(name, sizeof name, format, args);
    va_end(args);
    if (condition) {
        printf("PASS %s\n", name);
    } else {
        printf("FAIL %s (last message: %s)\n", name, last_message);
        failures++;
    }
}

static struct {
    fmi3SetDebugLoggingTYPE *SetDebugLogging;
    fmi3InstantiateCoSimulationTYPE *InstantiateCoSimulation;
    fmi3InstantiateModelExchangeTYPE *InstantiateModelExchange;
    fmi3FreeInstanceTYPE *FreeInstance;
    fmi3EnterInitializationModeTYPE *EnterInitializationMode;
    fmi3ExitInitializationModeTYPE *ExitInitializationMode;
    fmi3EnterEventModeTYPE *EnterEventMode;
    fmi3TerminateTYPE *Terminate;
    fmi3ResetTYPE *Reset;
    fmi3GetFloat64TYPE *GetFloat64;
    fmi3GetInt32TYPE *GetInt32;
    fmi3GetBooleanTYPE *GetBoolean;
    fmi3GetFloat32TYPE *GetFloat32;
    fmi3GetClockTYPE *GetClock;
    fmi3SetFloat64TYPE *SetFloat64;
    fmi3SetInt32TYPE *SetInt32;
    fmi3SetBooleanTYPE *SetBoolean;
    fmi3SetStringTYPE *SetString;
    fmi3GetFMUStateTYPE *GetFMUState;
    fmi3SetFMUStateTYPE *SetFMUState;
    fmi3FreeFMUStateTYPE *FreeFMUState;
    fmi3SerializedFMUStateSizeTYPE *SerializedFMUStateSize;
    fmi3SerializeFMUStateTYPE *SerializeFMUState;
    fmi3DeserializeFMUStateTYPE *DeserializeFMUState;
    fmi3GetNumberOfVariableDependenciesTYPE *GetNumberOfVariableDependencies;
    fmi3GetDirectionalDerivativeTYPE *GetDirectionalDerivative;
    fmi3EnterConfigurationModeTYPE *EnterConfigurationMode;
    fmi3UpdateDiscreteStatesTYPE *UpdateDiscreteStates;
    fmi3EnterStepModeTYPE *EnterStepMode;
    fmi3GetOutputDerivativesTYPE *GetOutputDerivatives;
    fmi3DoStepTYPE *DoStep;
    fmi3ActivateModelPartitionTYPE *ActivateModelPartition;
} f;

static void load(const char *path) {
    void *library = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (library == NULL) {
        fprintf(stderr, "dlopen %s: %s\n", path, dlerror());
        exit(3);
    }
#define LOAD(name) do { *(void **)(&f.name) = dlsym(library, "fmi3" #name); \
        if (f.name == NULL) { fprintf(stderr, "missing fmi3" #name "\n"); exit(3); } } while (0)
    LOAD(SetDebugLogging); LOAD(InstantiateCoSimulation); LOAD(InstantiateModelExchange); LOAD(FreeInstance);
    LOAD(EnterInitializationMode); LOAD(ExitInitializationMode); LOAD(EnterEventMode); LOAD(Terminate);
    LOAD(Reset); LOAD(GetFloat64); LOAD(GetInt32); LOAD(GetBoolean); LOAD(GetFloat32); LOAD(GetClock);
    LOAD(SetFloat64); LOAD(SetInt32); LOAD(SetBoolean); LOAD(SetString); LOAD(GetFMUState); LOAD(SetFMUState);
    LOAD(FreeFMUState); LOAD(SerializedFMUStateSize); LOAD(SerializeFMUState); LOAD(DeserializeFMUState);
    LOAD(GetNumberOfVariableDependencies); LOAD(GetDirectionalDerivative); LOAD(EnterConfigurationMode);
    LOAD(UpdateDiscreteStates); LOAD(EnterStepMode); LOAD(GetOutputDerivatives); LOAD(DoStep);
    LOAD(ActivateModelPartition);
#undef LOAD
}

static fmi3Instance instantiate(int early_return) {
    fmi3Instance c = f.InstantiateCoSimulation("fmi3", token, NULL, fmi3False, fmi3False, fmi3False,
                                               early_return ? fmi3True : fmi3False, NULL, 0, NULL, logger, NULL);
    if (c == NULL) {
        fprintf(stderr, "fmi3InstantiateCoSimulation failed: %s\n", last_message);
        exit(3);
    }
    return c;
}

static fmi3Status step(fmi3Instance c, double t, double dt, double force, fmi3Boolean *terminate,
                       fmi3Boolean *early, double *reached) {
    fmi3ValueReference vr = GB_VR_F_D;
    fmi3Boolean event = fmi3False;
    fmi3Status status = f.SetFloat64(c, &vr, 1, &force, 1);
    if (status != fmi3OK) return status;
    return f.DoStep(c, t, dt, fmi3True, &event, terminate, early, reached);
}

/* This master drives through F_d alone: the internal source (2 N by default) off, as granbeam_master.c does. */
static void source_off(fmi3Instance c) {
    fmi3ValueReference vr = GB_VR_SOURCE_F0;
    fmi3Float64 off = 0.0;
    f.SetFloat64(c, &vr, 1, &off, 1);
}

/* outputs in the order of the FMI 2.0 master: midspan, velocity, modal, strain[3], bead force */
static const fmi3ValueReference OUTPUTS[] = {GB_VR_MIDSPAN_DEFLECTION, GB_VR_MIDSPAN_VELOCITY,
                                              GB_VR_MODAL_DISPLACEMENT, GB_VR_STRAIN_1, GB_VR_BEAD_FORCE};
#define N_OUTPUTS 7

static int run(long steps, double dt, double amplitude, int modes) {
    fmi3Instance c = instantiate(0);
    fmi3ValueReference vr = GB_VR_MODES;
    fmi3Int32 value = modes;
    double out[N_OUTPUTS], reached;
    fmi3Boolean terminate, early;
    long k;
    int i;
    f.EnterInitializationMode(c, fmi3False, 0.0, 0.0, fmi3False, 0.0);
    f.SetInt32(c, &vr, 1, &value, 1);
    source_off(c);
    if (f.ExitInitializationMode(c) != fmi3OK) {
        fprintf(stderr, "initialization failed: %s\n", last_message);
        return 3;
    }
    for (k = 0; k < steps; k++) {
        double force = amplitude * sin(6.283185307179586 * 350.0 * k * dt);
        if (step(c, k * dt, dt, force, &terminate, &early, &reached) != fmi3OK || terminate) {
            printf("stopped %ld\n", k);
            break;
        }
        f.GetFloat64(c, OUTPUTS, 5, out, N_OUTPUTS);
        for (i = 0; i < N_OUTPUTS; i++) {
            printf(i ? " %.17g" : "%.17g", out[i]);
        }
        printf("\n");
    }
    f.Terminate(c);
    f.FreeInstance(c);
    return 0;
}

static double clock_s(clockid_t clock) {
    struct timespec t;
    clock_gettime(clock, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

/* As granbeam_master.c bench: 2 N at 350 Hz as F_d each step, the outputs read each step. */
static int bench(long steps, double dt, int modes) {
    double t0 = clock_s(CLOCK_MONOTONIC), c0 = clock_s(CLOCK_PROCESS_CPUTIME_ID), t1, c1, t2, c2;
    double out[N_OUTPUTS], reached;
    fmi3Boolean terminate, early;
    fmi3ValueReference vr = GB_VR_MODES;
    fmi3Int32 value = modes;
    fmi3Instance c = instantiate(0);
    long k;
    f.EnterInitializationMode(c, fmi3False, 0.0, 0.0, fmi3False, 0.0);
    f.SetInt32(c, &vr, 1, &value, 1);
    source_off(c);
    f.ExitInitializationMode(c);
    step(c, 0.0, dt, 0.0, &terminate, &early, &reached);
    t1 = clock_s(CLOCK_MONOTONIC);
    c1 = clock_s(CLOCK_PROCESS_CPUTIME_ID);
    for (k = 1; k < steps; k++) {
        if (step(c, k * dt, dt, 2.0 * sin(6.283185307179586 * 350.0 * k * dt), &terminate, &early, &reached)
            != fmi3OK) {
            fprintf(stderr, "step %ld failed: %s\n", k, last_message);
            return 1;
        }
        f.GetFloat64(c, OUTPUTS, 5, out, N_OUTPUTS);
    }
    t2 = clock_s(CLOCK_MONOTONIC);
    c2 = clock_s(CLOCK_PROCESS_CPUTIME_ID);
    printf("instantiate_to_first_step_s %.9g\ninstantiate_to_first_step_cpu_s %.9g\nrun_s %.9g\nrun_cpu_s %.9g\n"
           "steps %ld\n", t1 - t0, c1 - c0, t2 - t1, c2 - c1, steps - 1);
    f.Terminate(c);
    f.FreeInstance(c);
    return 0;
}

/* -- the state machine -------------------------------------------------------------------- */
enum { INSTANTIATED, INITIALIZATION, STEP_MODE, STEP_DISCARDED, TERMINATED, ERROR_STATE, STATES };
static const char *STATE_NAMES[STATES] = {"instantiated", "initializationMode", "stepMode", "stepDiscarded",
                                          "terminated", "error"};
static const char STATE_LETTERS[] = "INSDTE";

static fmi3Instance reach(int state, int steps) {
    fmi3Instance c = instantiate(0);
    fmi3Boolean terminate, early;
    double reached;
    int k;
    if (state == INSTANTIATED) return c;
    if (state == ERROR_STATE) {
        f.ExitInitializationMode(c);  /* not allowed when instantiated: fmi3Error */
        return c;
    }
    f.EnterInitializationMode(c, fmi3False, 0.0, 0.0, fmi3False, 0.0);
    if (state == INITIALIZATION) return c;
    f.ExitInitializationMode(c);
    for (k = 0; k < steps; k++) {
        step(c, k * DT, DT, 2.0 * sin(6.283185307179586 * 350.0 * k * DT), &terminate, &early, &reached);
    }
    if (state == STEP_DISCARDED) {
        step(c, steps * DT, 1e-9, 0.0, &terminate, &early, &reached);  /* below solver.min_step: fmi3Discard */
    } else if (state == TERMINATED) {
        f.Terminate(c);
    }
    return c;
}

static fmi3FMUState good_state;
static fmi3Byte *good_bytes;
static size_t good_size;

static fmi3Status call(int function, fmi3Instance c) {
    fmi3ValueReference vr = GB_VR_F_D;
    double real = 0.0, reached = 0.0;
    fmi3Float32 single = 0;
    fmi3Int32 integer = 0;
    fmi3Boolean boolean = 0, b2 = 0, b3 = 0, b4 = 0, b5 = 0;
    fmi3Clock clock = 0;
    fmi3String string = NULL;
    fmi3Status status;
    fmi3FMUState state = NULL;
    size_t size = 0;
    fmi3Byte *bytes;
    switch (function) {
    case 0: return f.SetDebugLogging(c, fmi3False, 0, NULL);
    case 1: return f.EnterInitializationMode(c, fmi3False, 0.0, 0.0, fmi3False, 0.0);
    case 2: return f.ExitInitializationMode(c);
    case 3: return f.EnterEventMode(c);
    case 4: return f.Terminate(c);
    case 5: return f.Reset(c);
    case 6: return f.GetFloat64(c, &vr, 1, &real, 1);
    case 7: return f.GetInt32(c, &vr, 0, &integer, 0);
    case 8: return f.GetBoolean(c, &vr, 0, &boolean, 0);
    case 9: return f.GetFloat32(c, &vr, 0, &single, 0);
    case 10: return f.SetFloat64(c, &vr, 1, &real, 1);
    case 11: return f.SetInt32(c, &vr, 0, &integer, 0);
    case 12: return f.SetBoolean(c, &vr, 0, &boolean, 0);
    case 13:
        status = f.GetFMUState(c, &state);
        if (state != NULL) f.FreeFMUState(c, &state);
        return status;
    case 14: return f.SetFMUState(c, good_state);
    case 15: return f.FreeFMUState(c, &state);
    case 16: return f.SerializedFMUStateSize(c, good_state, &size);
    case 17:
        bytes = (fmi3Byte *)malloc(good_size);
        status = f.SerializeFMUState(c, good_state, bytes, good_size);
        free(bytes);
        return status;
    case 18:
        status = f.DeserializeFMUState(c, good_bytes, good_size, &state);
        if (state != NULL) f.FreeFMUState(c, &state);
        return status;
    case 19: return f.GetNumberOfVariableDependencies(c, vr, &size);
    case 20: return f.GetDirectionalDerivative(c, &vr, 1, &vr, 1, &real, 1, &real, 1);
    case 21: return f.EnterConfigurationMode(c);
    case 22: return f.UpdateDiscreteStates(c, &boolean, &b2, &b3, &b4, &b5, &real);
    case 23: return f.EnterStepMode(c);
    case 24: return f.GetOutputDerivatives(c, &vr, 1, &integer, &real, 1);
    case 25: return f.DoStep(c, 5 * DT, DT, fmi3True, &boolean, &b2, &b3, &reached);
    case 26: return f.ActivateModelPartition(c, 0, 0.0);
    case 27: return f.GetClock(c, &vr, 0, &clock);
    case 28: return f.SetString(c, &vr, 0, &string, 0);
    }
    return fmi3Fatal;
}

/* The states each call is allowed in (I N S D T E: instantiated, initialization mode, step mode,
 * step discarded, terminated, error); the other types' getters and setters with no values have
 * nothing to refuse. */
static const struct { const char *name; const char *allowed; } TABLE[] = {
    {"fmi3SetDebugLogging", "INSDTE"}, {"fmi3EnterInitializationMode", "I"}, {"fmi3ExitInitializationMode", "N"},
    {"fmi3EnterEventMode", ""}, {"fmi3Terminate", "SDE"}, {"fmi3Reset", "INSDTE"}, {"fmi3GetFloat64", "INSDTE"},
    {"fmi3GetInt32", "INSDTE"}, {"fmi3GetBoolean", "INSDTE"}, {"fmi3GetFloat32 (none)", "INSDTE"},
    {"fmi3SetFloat64", "INS"}, {"fmi3SetInt32", "INS"}, {"fmi3SetBoolean", "INS"}, {"fmi3GetFMUState", "INSDT"},
    {"fmi3SetFMUState", "INSDTE"}, {"fmi3FreeFMUState", "INSDTE"}, {"fmi3SerializedFMUStateSize", "INSDTE"},
    {"fmi3SerializeFMUState", "INSDTE"}, {"fmi3DeserializeFMUState", "INSDTE"},
    {"fmi3GetNumberOfVariableDependencies", "INSDTE"}, {"fmi3GetDirectionalDerivative", ""},
    {"fmi3EnterConfigurationMode", ""}, {"fmi3UpdateDiscreteStates", ""}, {"fmi3EnterStepMode", ""},
    {"fmi3GetOutputDerivatives", ""}, {"fmi3DoStep", "S"}, {"fmi3ActivateModelPartition", ""},
    {"fmi3GetClock (none)", "INSDTE"}, {"fmi3SetString (none)", "INSDTE"},
};
#define CALLS (sizeof TABLE / sizeof TABLE[0])

static void state_machine(void) {
    size_t function;
    int state;
    for (function = 0; function < CALLS; function++) {
        for (state = 0; state < STATES; state++) {
            fmi3Instance c = reach(state, 5);
            int allowed = strchr(TABLE[function].allowed, STATE_LETTERS[state]) != NULL;
            fmi3Status status = call((int)function, c);
            expect(allowed ? status != fmi3Error : status == fmi3Error, "%s when %s: %s", TABLE[function].name,
                   STATE_NAMES[state], allowed ? "allowed" : "fmi3Error");
            if (!allowed) {
                expect(f.ExitInitializationMode(c) == fmi3Error && f.Reset(c) == fmi3OK,
                       "%s when %s: then in the error state, left by fmi3Reset", TABLE[function].name,
                       STATE_NAMES[state]);
            }
            f.FreeInstance(c);
        }
    }
}

/* -- hostile calls ------------------------------------------------------------------------- */
static const fmi3ValueReference ALL_FLOAT64[] = {
    0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 11, 12, 15, 16, 19, 20, 22, 23, 24, 25, 26, 27, 28, 29, 30, 33, VR_TIME};
#define N_FLOAT64 (sizeof ALL_FLOAT64 / sizeof ALL_FLOAT64[0])
#define N_FLOAT64_VALUES (N_FLOAT64 + 4)  /* gauge_positions and strain have 3 elements */
static const fmi3ValueReference ALL_INT32[] = {GB_VR_MODE, GB_VR_MODES, GB_VR_SOLVER_ESCAPE_REFINEMENT};
static const fmi3ValueReference ALL_BOOLEAN[] = {GB_VR_DAMPING_MEASURED, GB_VR_ESCAPED};

typedef struct snapshot {
    double real[N_FLOAT64_VALUES];
    fmi3Int32 integer[3];
    fmi3Boolean boolean[2];
} snapshot;

static void take(fmi3Instance c, snapshot *s) {
    memset(s, 0, sizeof *s);
    f.GetFloat64(c, ALL_FLOAT64, N_FLOAT64, s->real, N_FLOAT64_VALUES);
    f.GetInt32(c, ALL_INT32, 3, s->integer, 3);
    f.GetBoolean(c, ALL_BOOLEAN, 2, s->boolean, 2);
}

static double reference_step[N_FLOAT64_VALUES];

static void step_from(fmi3Instance c, fmi3FMUState state, double *out) {
    fmi3Boolean terminate, early;
    double reached;
    f.SetFMUState(c, state);
    step(c, 5 * DT, DT, 1.0, &terminate, &early, &reached);
    f.GetFloat64(c, ALL_FLOAT64, N_FLOAT64, out, N_FLOAT64_VALUES);
}

static void hostile(const char *name, fmi3Status want, fmi3Status (*call_it)(fmi3Instance)) {
    fmi3Instance c = reach(STEP_MODE, 5);
    snapshot before, after;
    double redone[N_FLOAT64_VALUES];
    fmi3Status status;
    take(c, &before);
    status = call_it(c);
    take(c, &after);
    expect(status == want, "%s: status %d (want %d)", name, (int)status, (int)want);
    expect(memcmp(&before, &after, sizeof before) == 0, "%s: nothing of the instance changed", name);
    step_from(c, good_state, redone);
    expect(memcmp(redone, reference_step, sizeof redone) == 0, "%s: fmi3SetFMUState recovers, bit for bit", name);
    f.FreeInstance(c);
}

static fmi3ValueReference VR_FD = GB_VR_F_D;
static fmi3Status set_nan(fmi3Instance c) { double x = NAN; return f.SetFloat64(c, &VR_FD, 1, &x, 1); }
static fmi3Status set_inf(fmi3Instance c) { double x = INFINITY; return f.SetFloat64(c, &VR_FD, 1, &x, 1); }
static fmi3Status set_half_good(fmi3Instance c) {
    fmi3ValueReference vr[2] = {GB_VR_F_D, GB_VR_SOURCE_FREQUENCY};
    double x[2] = {1.5, -INFINITY};
    return f.SetFloat64(c, vr, 2, x, 2);
}
static fmi3Status set_unknown(fmi3Instance c) { fmi3ValueReference vr = 9999; double x = 0; return f.SetFloat64(c, &vr, 1, &x, 1); }
static fmi3Status set_element(fmi3Instance c) {  /* strain[2]'s FMI 2.0 reference: not an FMI 3.0 one */
    fmi3ValueReference vr = GB_VR_STRAIN_2;
    double x = 0;
    return f.SetFloat64(c, &vr, 1, &x, 1);
}
static fmi3Status get_element(fmi3Instance c) {
    fmi3ValueReference vr = GB_VR_GAUGE_POSITION_3;
    double x = 0;
    return f.GetFloat64(c, &vr, 1, &x, 1);
}
static fmi3Status get_short(fmi3Instance c) {  /* strain has 3 values */
    fmi3ValueReference vr = GB_VR_STRAIN_1;
    double x[3];
    return f.GetFloat64(c, &vr, 1, x, 2);
}
static fmi3Status set_long(fmi3Instance c) { double x[2] = {1, 2}; return f.SetFloat64(c, &VR_FD, 1, x, 2); }
static fmi3Status set_time(fmi3Instance c) {
    fmi3ValueReference vr = VR_TIME;
    double x = 1;
    return f.SetFloat64(c, &vr, 1, &x, 1);
}
static fmi3Status set_gauges(fmi3Instance c) {  /* fixed after initialization */
    fmi3ValueReference vr = GB_VR_GAUGE_POSITION_1;
    double x[3] = {0.1, 0.11, 0.12};
    return f.SetFloat64(c, &vr, 1, x, 3);
}
static fmi3Status set_null_vr(fmi3Instance c) { double x = 0; return f.SetFloat64(c, NULL, 1, &x, 1); }
static fmi3Status set_null_value(fmi3Instance c) { return f.SetFloat64(c, &VR_FD, 1, NULL, 1); }
static fmi3Status get_null_value(fmi3Instance c) { return f.GetFloat64(c, &VR_FD, 1, NULL, 1); }
static fmi3Status set_float32(fmi3Instance c) { fmi3Float32 x = 1; return f.GetFloat32(c, &VR_FD, 1, &x, 1); }
static fmi3Status step_nan(fmi3Instance c) {
    fmi3Boolean a, b, e;
    double t;
    return f.DoStep(c, 5 * DT, NAN, fmi3True, &a, &b, &e, &t);
}
static fmi3Status step_inf(fmi3Instance c) {
    fmi3Boolean a, b, e;
    double t;
    return f.DoStep(c, 5 * DT, INFINITY, fmi3True, &a, &b, &e, &t);
}
static fmi3Status step_wrong_time(fmi3Instance c) {
    fmi3Boolean a, b, e;
    double t;
    return f.DoStep(c, 1.0, DT, fmi3True, &a, &b, &e, &t);
}
static fmi3Status step_too_long(fmi3Instance c) {
    fmi3Boolean a, b, e;
    double t;
    return f.DoStep(c, 5 * DT, 1e9, fmi3True, &a, &b, &e, &t);
}
static fmi3Status step_null_outputs(fmi3Instance c) { return f.DoStep(c, 5 * DT, DT, fmi3True, NULL, NULL, NULL, NULL); }
static fmi3Status set_state_null(fmi3Instance c) { return f.SetFMUState(c, NULL); }
static fmi3Status serialize_short(fmi3Instance c) {
    fmi3Byte small[16];
    return f.SerializeFMUState(c, good_state, small, sizeof small);
}
static fmi3Status debug_unknown(fmi3Instance c) {
    fmi3String category = "logNothing";
    return f.SetDebugLogging(c, fmi3True, 1, &category);
}

static void bad_bytes(const char *name, const fmi3Byte *bytes, size_t size) {
    fmi3Instance c = reach(STEP_MODE, 5);
    fmi3FMUState kept = NULL;
    double redone[N_FLOAT64_VALUES];
    f.DeserializeFMUState(c, good_bytes, good_size, &kept);
    expect(f.DeserializeFMUState(c, bytes, size, &kept) == fmi3Error, "%s: fmi3Error", name);
    step_from(c, kept, redone);
    expect(memcmp(redone, reference_step, sizeof redone) == 0, "%s: the state passed in is untouched", name);
    f.FreeFMUState(c, &kept);
    f.FreeInstance(c);
}

static void states_and_bytes(void) {
    fmi3Byte *copy = (fmi3Byte *)malloc(good_size);
    size_t i;
    const size_t cuts[] = {0, 1, 8, 40, 100};
    char name[128];
    for (i = 0; i < sizeof cuts / sizeof cuts[0]; i++) {
        snprintf(name, sizeof name, "a state truncated to %lu bytes", (unsigned long)cuts[i]);
        bad_bytes(name, good_bytes, cuts[i]);
    }
    bad_bytes("a state one byte short", good_bytes, good_size - 1);
    for (i = 0; i < good_size; i += good_size / 13 + 1) {
        memcpy(copy, good_bytes, good_size);
        copy[i] ^= 0x40;
        snprintf(name, sizeof name, "a state with byte %lu flipped", (unsigned long)i);
        bad_bytes(name, copy, good_size);
    }
    free(copy);
}

static void arrays_and_all_or_nothing(void) {
    fmi3Instance c = reach(INITIALIZATION, 0);
    fmi3ValueReference vr[2] = {GB_VR_BEAM_LENGTH, GB_VR_LOAD_ORDER}, gauges = GB_VR_GAUGE_POSITION_1;
    double values[2] = {0.7, 2.5}, got = 0.0, positions[3] = {0.05, 0.11, NAN}, read[3];
    expect(f.SetFloat64(c, vr, 2, values, 2) == fmi3Error && strstr(last_message, "load.order = 2.5") != NULL,
           "fmi3SetFloat64 {beam.length = 0.7, load.order = 2.5}: fmi3Error naming load.order");
    f.GetFloat64(c, vr, 1, &got, 1);
    expect(got == 0.22, "beam.length is still 0.22 (got %g)", got);
    f.Reset(c);
    f.EnterInitializationMode(c, fmi3False, 0.0, 0.0, fmi3False, 0.0);
    expect(f.SetFloat64(c, &gauges, 1, positions, 3) == fmi3Error, "gauge_positions {0.05, 0.11, NaN}: fmi3Error");
    f.GetFloat64(c, &gauges, 1, read, 3);
    expect(read[0] == 0.095 && read[1] == 0.11 && read[2] == 0.125, "and the array is unchanged");
    f.Reset(c);
    f.EnterInitializationMode(c, fmi3False, 0.0, 0.0, fmi3False, 0.0);
    positions[2] = 0.2;
    expect(f.SetFloat64(c, &gauges, 1, positions, 3) == fmi3OK && f.ExitInitializationMode(c) == fmi3OK,
           "gauge_positions {0.05, 0.11, 0.2} set as one array");
    f.GetFloat64(c, &gauges, 1, read, 3);
    expect(read[0] == 0.05 && read[2] == 0.2, "and read back");
    f.FreeInstance(c);
}

static void stop_time_and_escape(void) {
    fmi3Instance c = instantiate(0);
    fmi3Boolean a = 0, terminate = 0, early = 0;
    double reached = -1;
    int k, done = 0;
    f.EnterInitializationMode(c, fmi3False, 0.0, 0.0, fmi3True, 0.01);
    f.ExitInitializationMode(c);
    expect(f.DoStep(c, 0.0, 1e9, fmi3True, &a, &terminate, &early, &reached) == fmi3Error
           && strstr(last_message, "stop time 0.01") != NULL && strstr(last_message, "1000000000") != NULL,
           "a step past the stop time: fmi3Error naming both times");
    f.FreeInstance(c);
    for (k = 0; k < 2; k++) {  /* a held 50 N throws the beam out of the well within a few steps */
        int early_allowed = k;
        int n;
        c = instantiate(early_allowed);
        f.EnterInitializationMode(c, fmi3False, 0.0, 0.0, fmi3False, 0.0);
        f.ExitInitializationMode(c);
        done = 0;
        for (n = 0; n < 400 && !done; n++) {
            fmi3Status status = step(c, n * DT, DT, 50.0, &terminate, &early, &reached);
            if (terminate) {
                fmi3ValueReference flag = GB_VR_ESCAPED;
                fmi3Boolean escaped = 0;
                f.GetBoolean(c, &flag, 1, &escaped, 1);
                done = 1;
                expect(status == fmi3OK && escaped, "escape (earlyReturnAllowed = %d): fmi3OK, terminateSimulation, "
                       "escaped", early_allowed);
                if (early_allowed) {
                    expect(early && reached > n * DT && reached < (n + 1) * DT,
                           "early return inside the step, at the escape time %.9g s", reached);
                } else {
                    expect(!early && reached == (n + 1) * DT, "no early return: lastSuccessfulTime is the step's end");
                }
                expect(step(c, (n + 1) * DT, DT, 50.0, &terminate, &early, &reached) == fmi3Discard,
                       "a step after the escape is fmi3Discard");
                expect(f.Terminate(c) == fmi3OK, "and fmi3Terminate");
            }
        }
        expect(done, "the beam escaped (earlyReturnAllowed = %d)", early_allowed);
        f.FreeInstance(c);
    }
}

static void instantiation(void) {
    expect(f.InstantiateCoSimulation("x", "{wrong}", NULL, 0, 0, 0, 0, NULL, 0, NULL, logger, NULL) == NULL,
           "a wrong instantiation token");
    expect(f.InstantiateCoSimulation("x", NULL, NULL, 0, 0, 0, 0, NULL, 0, NULL, NULL, NULL) == NULL, "token NULL");
    expect(f.InstantiateCoSimulation("x", token, NULL, 0, 0, fmi3True, 0, NULL, 0, NULL, logger, NULL) == NULL,
           "eventModeUsed = true is refused (no event mode)");
    expect(f.InstantiateModelExchange("x", token, NULL, 0, 0, NULL, logger) == NULL, "model exchange is refused");
    f.FreeInstance(NULL);
    expect(f.ExitInitializationMode(NULL) == fmi3Error && f.Reset(NULL) == fmi3Error, "a NULL instance: fmi3Error");
}

static int hostile_checks(void) {
    fmi3Instance good = reach(STEP_MODE, 5);
    f.GetFMUState(good, &good_state);
    f.SerializedFMUStateSize(good, good_state, &good_size);
    good_bytes = (fmi3Byte *)malloc(good_size);
    f.SerializeFMUState(good, good_state, good_bytes, good_size);
    step_from(good, good_state, reference_step);
    expect(reference_step[23] != 0.0, "the reference step moves the beam");
    state_machine();
    hostile("F_d = NaN", fmi3Error, set_nan);
    hostile("F_d = +inf", fmi3Error, set_inf);
    hostile("{F_d = 1.5, source.frequency = -inf}", fmi3Error, set_half_good);
    hostile("valueReference 9999", fmi3Error, set_unknown);
    hostile("set strain[2]'s FMI 2.0 reference", fmi3Error, set_element);
    hostile("get gauge_positions[3]'s FMI 2.0 reference", fmi3Error, get_element);
    hostile("get strain with nValues = 2", fmi3Error, get_short);
    hostile("set F_d with nValues = 2", fmi3Error, set_long);
    hostile("set time", fmi3Error, set_time);
    hostile("set gauge_positions after initialization", fmi3Error, set_gauges);
    hostile("fmi3SetFloat64 valueReferences = NULL", fmi3Error, set_null_vr);
    hostile("fmi3SetFloat64 values = NULL", fmi3Error, set_null_value);
    hostile("fmi3GetFloat64 values = NULL", fmi3Error, get_null_value);
    hostile("fmi3GetFloat32 of a Float64", fmi3Error, set_float32);
    hostile("doStep of NaN", fmi3Discard, step_nan);
    hostile("doStep of +inf", fmi3Error, step_inf);
    hostile("doStep from a wrong time", fmi3Discard, step_wrong_time);
    hostile("doStep of 1e9 s without a stop time", fmi3Error, step_too_long);
    hostile("doStep with NULL outputs", fmi3Error, step_null_outputs);
    hostile("fmi3SetFMUState(NULL)", fmi3Error, set_state_null);
    hostile("fmi3SerializeFMUState into 16 bytes", fmi3Error, serialize_short);
    hostile("fmi3SetDebugLogging of an unknown category", fmi3Error, debug_unknown);
    arrays_and_all_or_nothing();
    stop_time_and_escape();
    states_and_bytes();
    instantiation();
    f.FreeFMUState(good, &good_state);
    f.FreeInstance(good);
    free(good_bytes);
    printf("%d failed\n", failures);
    return failures == 0 ? 0 : 1;
}

int main(int argc, char **argv) {
    if (argc < 4) {
        fprintf(stderr, "usage: %s run|bench|hostile LIB TOKEN ...\n", argv[0]);
        return 2;
    }
    load(argv[2]);
    token = argv[3];
    if (strcmp(argv[1], "run") == 0 && argc >= 7) {
        return run(atol(argv[4]), atof(argv[5]), atof(argv[6]), argc > 7 ? atoi(argv[7]) : 1);
    }
    if (strcmp(argv[1], "bench") == 0 && argc >= 6) {
        return bench(atol(argv[4]), atof(argv[5]), argc > 6 ? atoi(argv[6]) : 1);
    }
    if (strcmp(argv[1], "hostile") == 0) {
        return hostile_checks();
    }
    fprintf(stderr, "usage: %s run|bench|hostile LIB TOKEN ...\n", argv[0]);
    return 2;
}
