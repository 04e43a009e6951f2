/* A hostile FMI 2.0 master for the native granbeam FMU (tests/test_fmu_native.py): it makes
 * every call of the co-simulation API in every state of the state machine and checks the
 * status against the standard's table, then makes the calls a careless or hostile master
 * makes (NaN, infinities, wrong value references, NULL arrays, truncated and corrupted
 * serialized states, steps past the stop time, calls after an error) and checks that each
 * gets an error status and leaves the instance as it was. Built with the FMU's sources/
 * headers; run plainly, under ASan/UBSan and under valgrind by the tests.
 *
 *   fmi2_hostile LIB GUID      one "PASS name" or "FAIL name" line a check, then "N failed"
 *
 * Exit status 0 when every check passed.
 */
#define _POSIX_C_SOURCE 200809L
#include <dlfcn.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "beam_model.h"

#define DT 5e-5

static int failures = 0;
static char last_message[1024] = "";
static const char *guid;

static void logger(fmi2ComponentEnvironment environment, fmi2String instance, fmi2Status status,
                   fmi2String category, fmi2String message, ...) {
    va_list args;
    (void)environment; (void)instance; (void)status; (void)category;
    va_start(args, message);
    vsnprintf(last_message, sizeof last_message, message, args);
    va_end(args);
}

static const fmi2CallbackFunctions CALLBACKS = {logger, calloc, free, NULL, NULL};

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

/* every fmi2 function of the FMU */
static struct {
    fmi2SetDebugLoggingTYPE *SetDebugLogging;
    fmi2InstantiateTYPE *Instantiate;
    fmi2FreeInstanceTYPE *FreeInstance;
    fmi2SetupExperimentTYPE *SetupExperiment;
    fmi2EnterInitializationModeTYPE *EnterInitializationMode;
    fmi2ExitInitializationModeTYPE *ExitInitializationMode;
    fmi2TerminateTYPE *Terminate;
    fmi2ResetTYPE *Reset;
    fmi2GetRealTYPE *GetReal;
    fmi2GetIntegerTYPE *GetInteger;
    fmi2GetBooleanTYPE *GetBoolean;
    fmi2GetStringTYPE *GetString;
    fmi2SetRealTYPE *SetReal;
    fmi2SetIntegerTYPE *SetInteger;
    fmi2SetBooleanTYPE *SetBoolean;
    fmi2SetStringTYPE *SetString;
    fmi2GetFMUstateTYPE *GetFMUstate;
    fmi2SetFMUstateTYPE *SetFMUstate;
    fmi2FreeFMUstateTYPE *FreeFMUstate;
    fmi2SerializedFMUstateSizeTYPE *SerializedFMUstateSize;
    fmi2SerializeFMUstateTYPE *SerializeFMUstate;
    fmi2DeSerializeFMUstateTYPE *DeSerializeFMUstate;
    fmi2GetDirectionalDerivativeTYPE *GetDirectionalDerivative;
    fmi2SetRealInputDerivativesTYPE *SetRealInputDerivatives;
    fmi2GetRealOutputDerivativesTYPE *GetRealOutputDerivatives;
    fmi2DoStepTYPE *DoStep;
    fmi2CancelStepTYPE *CancelStep;
    fmi2GetStatusTYPE *GetStatus;
    fmi2GetRealStatusTYPE *GetRealStatus;
    fmi2GetIntegerStatusTYPE *GetIntegerStatus;
    fmi2GetBooleanStatusTYPE *GetBooleanStatus;
    fmi2GetStringStatusTYPE *GetStringStatus;
} f;

static void load(const char *path) {
    void *library = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (library == NULL) {
        fprintf(stderr, "dlopen %s: %s\n", path, dlerror());
        exit(3);
    }
#define LOAD(name) do { *(void **)(&f.name) = dlsym(library, "fmi2" #name); \
        if (f.name == NULL) { fprintf(stderr, "missing fmi2" #name "\n"); exit(3); } } while (0)
    LOAD(SetDebugLogging); LOAD(Instantiate); LOAD(FreeInstance); LOAD(SetupExperiment);
    LOAD(EnterInitializationMode); LOAD(ExitInitializationMode); LOAD(Terminate); LOAD(Reset);
    LOAD(GetReal); LOAD(GetInteger); LOAD(GetBoolean); LOAD(GetString);
    LOAD(SetReal); LOAD(SetInteger); LOAD(SetBoolean); LOAD(SetString);
    LOAD(GetFMUstate); LOAD(SetFMUstate); LOAD(FreeFMUstate); LOAD(SerializedFMUstateSize);
    LOAD(SerializeFMUstate); LOAD(DeSerializeFMUstate); LOAD(GetDirectionalDerivative);
    LOAD(SetRealInputDerivatives); LOAD(GetRealOutputDerivatives); LOAD(DoStep); LOAD(CancelStep);
    LOAD(GetStatus); LOAD(GetRealStatus); LOAD(GetIntegerStatus); LOAD(GetBooleanStatus); LOAD(GetStringStatus);
#undef LOAD
}

/* -- states ------------------------------------------------------------------------------ */
enum { INSTANTIATED, INITIALIZATION, STEP_COMPLETE, STEP_FAILED, TERMINATED, ERROR_STATE, STATES };
static const char *STATE_NAMES[STATES] = {"instantiated", "initializationMode", "stepComplete", "stepFailed",
                                          "terminated", "error"};

static fmi2Component instantiate(void) {
    fmi2Component c = f.Instantiate("hostile", fmi2CoSimulation, guid, "", &CALLBACKS, fmi2False, fmi2False);
    if (c == NULL) {
        fprintf(stderr, "fmi2Instantiate failed: %s\n", last_message);
        exit(3);
    }
    return c;
}

/* An instance in `state` (stepComplete after `steps` driven steps from t = 0). */
static fmi2Component reach(int state, int steps) {
    fmi2Component c = instantiate();
    fmi2ValueReference vr = GB_VR_F_D;
    int k;
    if (state == INSTANTIATED) return c;
    if (state == ERROR_STATE) {
        f.DoStep(c, 0.0, DT, fmi2True);  /* not allowed when instantiated: fmi2Error */
        return c;
    }
    f.SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0);
    f.EnterInitializationMode(c);
    if (state == INITIALIZATION) return c;
    f.ExitInitializationMode(c);
    for (k = 0; k < steps; k++) {
        double force = 2.0 * sin(6.283185307179586 * 350.0 * k * DT);
        f.SetReal(c, &vr, 1, &force);
        f.DoStep(c, k * DT, DT, fmi2True);
    }
    if (state == STEP_FAILED) {
        f.DoStep(c, steps * DT, 1e-9, fmi2True);  /* below solver.min_step: fmi2Discard */
    } else if (state == TERMINATED) {
        f.Terminate(c);
    }
    return c;
}

static const fmi2ValueReference ALL_REAL[] = {
    0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 11, 12, 15, 16, 17, 18, 19, 20, 22, 23, 24, 25, 26, 27, 28, 29, 30, 31, 32, 33};
#define N_REAL (sizeof ALL_REAL / sizeof ALL_REAL[0])
static const fmi2ValueReference ALL_INTEGER[] = {GB_VR_MODE, GB_VR_MODES, GB_VR_SOLVER_ESCAPE_REFINEMENT};
static const fmi2ValueReference ALL_BOOLEAN[] = {GB_VR_DAMPING_MEASURED, GB_VR_ESCAPED};

/* Everything a master can read of an initialized instance (values, time, terminated flag). */
typedef struct snapshot {
    double real[N_REAL];
    int integer[3], boolean[2];
    double time;
    int terminated;
} snapshot;

static void take(fmi2Component c, snapshot *s) {
    fmi2Boolean flags[2] = {0, 0}, terminated = 0;
    memset(s, 0, sizeof *s);
    f.GetReal(c, ALL_REAL, N_REAL, s->real);
    f.GetInteger(c, ALL_INTEGER, 3, s->integer);
    f.GetBoolean(c, ALL_BOOLEAN, 2, flags);
    s->boolean[0] = flags[0];
    s->boolean[1] = flags[1];
    f.GetRealStatus(c, fmi2LastSuccessfulTime, &s->time);
    f.GetBooleanStatus(c, fmi2Terminated, &terminated);
    s->terminated = terminated;
}

static int unchanged(const snapshot *a, const snapshot *b) { return memcmp(a, b, sizeof *a) == 0; }

/* -- the state machine table ------------------------------------------------------------- */
static fmi2FMUstate good_state;       /* of another instance, step complete */
static fmi2Byte *good_bytes;
static size_t good_size;

static fmi2Status call(int function, fmi2Component c) {
    fmi2ValueReference vr = GB_VR_F_D;
    double real = 0.0;
    fmi2Integer integer = 0;
    fmi2Boolean boolean = 0;
    fmi2String string = NULL;
    fmi2Status status = fmi2OK;
    fmi2FMUstate state = NULL;
    size_t size = 0;
    fmi2Byte *bytes;
    switch (function) {
    case 0: return f.SetDebugLogging(c, fmi2False, 0, NULL);
    case 1: return f.SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0);
    case 2: return f.EnterInitializationMode(c);
    case 3: return f.ExitInitializationMode(c);
    case 4: return f.Terminate(c);
    case 5: return f.Reset(c);
    case 6: return f.GetReal(c, &vr, 1, &real);
    case 7: return f.GetInteger(c, &vr, 0, &integer);
    case 8: return f.GetBoolean(c, &vr, 0, &boolean);
    case 9: return f.GetString(c, &vr, 0, &string);
    case 10: return f.SetReal(c, &vr, 1, &real);
    case 11: return f.SetInteger(c, &vr, 0, &integer);
    case 12: return f.SetBoolean(c, &vr, 0, &boolean);
    case 13: return f.SetString(c, &vr, 0, &string);
    case 14:
        status = f.GetFMUstate(c, &state);
        if (state != NULL) f.FreeFMUstate(c, &state);
        return status;
    case 15: return f.SetFMUstate(c, good_state);
    case 16: return f.FreeFMUstate(c, &state);
    case 17: return f.SerializedFMUstateSize(c, good_state, &size);
    case 18:
        bytes = (fmi2Byte *)malloc(good_size);
        status = f.SerializeFMUstate(c, good_state, bytes, good_size);
        free(bytes);
        return status;
    case 19:
        status = f.DeSerializeFMUstate(c, good_bytes, good_size, &state);
        if (state != NULL) {
            fmi2Status freed = f.FreeFMUstate(c, &state);
            (void)freed;
        }
        return status;
    case 20: return f.GetDirectionalDerivative(c, &vr, 1, &vr, 1, &real, &real);
    case 21: return f.SetRealInputDerivatives(c, &vr, 1, &integer, &real);
    case 22: return f.GetRealOutputDerivatives(c, &vr, 1, &integer, &real);
    case 23: return f.DoStep(c, 5 * DT, DT, fmi2True);
    case 24: return f.CancelStep(c);
    case 25: return f.GetStatus(c, fmi2DoStepStatus, &status);
    case 26: return f.GetRealStatus(c, fmi2LastSuccessfulTime, &real);
    case 27: return f.GetIntegerStatus(c, fmi2DoStepStatus, &integer);
    case 28: return f.GetBooleanStatus(c, fmi2Terminated, &boolean);
    case 29: return f.GetStringStatus(c, fmi2DoStepStatus, &string);
    }
    return fmi2Fatal;
}

/* For each call, the states it is allowed in: I N C F T E (instantiated, initialization,
 * step complete, step failed, terminated, error), FMI 2.0 section 4.2.4 with the error state
 * of 2.1.3; an allowed call does not return fmi2Error, a refused one does. */
static const struct { const char *name; const char *allowed; } TABLE[] = {
    {"fmi2SetDebugLogging", "INCFTE"}, {"fmi2SetupExperiment", "I"}, {"fmi2EnterInitializationMode", "I"},
    {"fmi2ExitInitializationMode", "N"}, {"fmi2Terminate", "CFE"}, {"fmi2Reset", "INCFTE"},
    {"fmi2GetReal", "NCFTE"}, {"fmi2GetInteger", "NCFTE"}, {"fmi2GetBoolean", "NCFTE"}, {"fmi2GetString", "NCFTE"},
    {"fmi2SetReal", "INC"}, {"fmi2SetInteger", "INC"}, {"fmi2SetBoolean", "INC"}, {"fmi2SetString", "INC"},
    {"fmi2GetFMUstate", "INCFT"}, {"fmi2SetFMUstate", "INCFTE"}, {"fmi2FreeFMUstate", "INCFTE"},
    {"fmi2SerializedFMUstateSize", "INCFTE"}, {"fmi2SerializeFMUstate", "INCFTE"},
    {"fmi2DeSerializeFMUstate", "INCFTE"}, {"fmi2GetDirectionalDerivative", ""},
    {"fmi2SetRealInputDerivatives", ""}, {"fmi2GetRealOutputDerivatives", ""}, {"fmi2DoStep", "C"},
    {"fmi2CancelStep", ""}, {"fmi2GetStatus", "CFTE"}, {"fmi2GetRealStatus", "CFTE"},
    {"fmi2GetIntegerStatus", "CFTE"}, {"fmi2GetBooleanStatus", "CFTE"}, {"fmi2GetStringStatus", "CFTE"},
};
#define CALLS (sizeof TABLE / sizeof TABLE[0])
static const char STATE_LETTERS[] = "INCFTE";

static void state_machine(void) {
    size_t function;
    int state;
    for (function = 0; function < CALLS; function++) {
        for (state = 0; state < STATES; state++) {
            fmi2Component c = reach(state, 5);
            int allowed = strchr(TABLE[function].allowed, STATE_LETTERS[state]) != NULL;
            fmi2Status status = call((int)function, c);
            expect(allowed ? status != fmi2Error : status == fmi2Error, "%s when %s: %s", TABLE[function].name,
                   STATE_NAMES[state], allowed ? "allowed" : "fmi2Error");
            if (!allowed) {  /* a refused call leaves the instance in the error state */
                expect(f.DoStep(c, 5 * DT, DT, fmi2True) == fmi2Error && f.Reset(c) == fmi2OK,
                       "%s when %s: then in the error state, left by fmi2Reset", TABLE[function].name,
                       STATE_NAMES[state]);
            }
            f.FreeInstance(c);
        }
    }
}

/* -- hostile calls ------------------------------------------------------------------------- */
/* The outputs one driven step from the good state gives, for comparison after a recovery. */
static double reference_step[N_REAL];

static void step_from(fmi2Component c, fmi2FMUstate state, double *out) {
    fmi2ValueReference vr = GB_VR_F_D;
    double force = 1.0;
    f.SetFMUstate(c, state);
    f.SetReal(c, &vr, 1, &force);
    f.DoStep(c, 5 * DT, DT, fmi2True);
    f.GetReal(c, ALL_REAL, N_REAL, out);
}

/* One hostile call on a fresh step-complete instance: it must return `want` (an error
 * status), leave every readable value as it was, and the instance must recover from the
 * good state bit for bit. */
static void hostile(const char *name, fmi2Status want, fmi2Status (*call_it)(fmi2Component)) {
    fmi2Component c = reach(STEP_COMPLETE, 5);
    snapshot before, after;
    double redone[N_REAL];
    fmi2Status status;
    take(c, &before);
    status = call_it(c);
    take(c, &after);
    expect(status == want, "%s: status %d (want %d)", name, (int)status, (int)want);
    expect(unchanged(&before, &after), "%s: nothing of the instance changed", name);
    step_from(c, good_state, redone);
    expect(memcmp(redone, reference_step, sizeof redone) == 0, "%s: fmi2SetFMUstate recovers, bit for bit", name);
    f.FreeInstance(c);
}

static fmi2ValueReference VR_FD = GB_VR_F_D;
static fmi2Status set_nan(fmi2Component c) { double x = NAN; return f.SetReal(c, &VR_FD, 1, &x); }
static fmi2Status set_inf(fmi2Component c) { double x = INFINITY; return f.SetReal(c, &VR_FD, 1, &x); }
static fmi2Status set_minus_inf(fmi2Component c) { double x = -INFINITY; return f.SetReal(c, &VR_FD, 1, &x); }
static fmi2Status set_half_good(fmi2Component c) {  /* F_d good, source.F0 NaN: all or nothing */
    fmi2ValueReference vr[2] = {GB_VR_F_D, GB_VR_SOURCE_F0};
    double x[2] = {1.5, NAN};
    return f.SetReal(c, vr, 2, x);
}
static fmi2Status set_unknown(fmi2Component c) { fmi2ValueReference vr = 9999; double x = 0; return f.SetReal(c, &vr, 1, &x); }
static fmi2Status set_huge_vr(fmi2Component c) {
    fmi2ValueReference vr = 0xffffffffu;
    double x = 0;
    return f.SetReal(c, &vr, 1, &x);
}
static fmi2Status set_output(fmi2Component c) {
    fmi2ValueReference vr = GB_VR_MIDSPAN_DEFLECTION;
    double x = 1;
    return f.SetReal(c, &vr, 1, &x);
}
static fmi2Status set_boolean_as_real(fmi2Component c) {
    fmi2ValueReference vr = GB_VR_ESCAPED;
    double x = 1;
    return f.SetReal(c, &vr, 1, &x);
}
static fmi2Status set_fixed(fmi2Component c) {
    fmi2ValueReference vr = GB_VR_BEAM_LENGTH;
    double x = 0.3;
    return f.SetReal(c, &vr, 1, &x);
}
static fmi2Status set_null_vr(fmi2Component c) { double x = 0; return f.SetReal(c, NULL, 1, &x); }
static fmi2Status set_null_value(fmi2Component c) { return f.SetReal(c, &VR_FD, 1, NULL); }
static fmi2Status get_null_vr(fmi2Component c) { double x; return f.GetReal(c, NULL, 1, &x); }
static fmi2Status get_null_value(fmi2Component c) { return f.GetReal(c, &VR_FD, 1, NULL); }
static fmi2Status get_unknown(fmi2Component c) { fmi2ValueReference vr = 35; double x; return f.GetReal(c, &vr, 1, &x); }
static fmi2Status get_integer_as_real(fmi2Component c) {
    fmi2ValueReference vr = GB_VR_MODES;
    double x;
    return f.GetReal(c, &vr, 1, &x);
}
static fmi2Status set_integer_null(fmi2Component c) { return f.SetInteger(c, NULL, 2, NULL); }
static fmi2Status set_boolean_null(fmi2Component c) { return f.SetBoolean(c, &VR_FD, 1, NULL); }
static fmi2Status set_string(fmi2Component c) { fmi2String s = "x"; return f.SetString(c, &VR_FD, 1, &s); }
static fmi2Status get_string_null(fmi2Component c) { return f.GetString(c, NULL, 1, NULL); }
static fmi2Status step_nan(fmi2Component c) { return f.DoStep(c, 5 * DT, NAN, fmi2True); }
static fmi2Status step_inf(fmi2Component c) { return f.DoStep(c, 5 * DT, INFINITY, fmi2True); }
static fmi2Status step_negative(fmi2Component c) { return f.DoStep(c, 5 * DT, -DT, fmi2True); }
static fmi2Status step_zero(fmi2Component c) { return f.DoStep(c, 5 * DT, 0.0, fmi2True); }
static fmi2Status step_nan_time(fmi2Component c) { return f.DoStep(c, NAN, DT, fmi2True); }
static fmi2Status step_wrong_time(fmi2Component c) { return f.DoStep(c, 1.0, DT, fmi2True); }
static fmi2Status step_too_long(fmi2Component c) { return f.DoStep(c, 5 * DT, 1e9, fmi2True); }
static fmi2Status set_state_null(fmi2Component c) { return f.SetFMUstate(c, NULL); }
static fmi2Status get_state_null(fmi2Component c) { return f.GetFMUstate(c, NULL); }
static fmi2Status size_null(fmi2Component c) { return f.SerializedFMUstateSize(c, good_state, NULL); }
static fmi2Status serialize_short(fmi2Component c) {
    fmi2Byte small[16];
    return f.SerializeFMUstate(c, good_state, small, sizeof small);
}
static fmi2Status serialize_null(fmi2Component c) { return f.SerializeFMUstate(c, good_state, NULL, good_size); }
static fmi2Status deserialize_null(fmi2Component c) {
    fmi2FMUstate s = NULL;
    return f.DeSerializeFMUstate(c, NULL, good_size, &s);
}
static fmi2Status debug_unknown(fmi2Component c) {
    fmi2String category = "logNothing";
    return f.SetDebugLogging(c, fmi2True, 1, &category);
}
static fmi2Status debug_null(fmi2Component c) { return f.SetDebugLogging(c, fmi2True, 2, NULL); }
static fmi2Status status_null(fmi2Component c) { return f.GetStatus(c, fmi2DoStepStatus, NULL); }
static fmi2Status exit_twice(fmi2Component c) { return f.ExitInitializationMode(c); }
static fmi2Status setup_twice(fmi2Component c) { return f.SetupExperiment(c, fmi2False, 0, 0, fmi2False, 0); }

/* Bytes refused by fmi2DeSerializeFMUstate into an existing state leave that state usable. */
static void bad_bytes(const char *name, const fmi2Byte *bytes, size_t size) {
    fmi2Component c = reach(STEP_COMPLETE, 5);
    fmi2FMUstate kept = NULL;
    double redone[N_REAL];
    f.DeSerializeFMUstate(c, good_bytes, good_size, &kept);
    expect(f.DeSerializeFMUstate(c, bytes, size, &kept) == fmi2Error, "%s: fmi2Error", name);
    step_from(c, kept, redone);
    expect(memcmp(redone, reference_step, sizeof redone) == 0, "%s: the state passed in is untouched", name);
    f.FreeFMUstate(c, &kept);
    f.FreeInstance(c);
}

static void states_and_bytes(void) {
    fmi2Byte *copy = (fmi2Byte *)malloc(good_size);
    size_t cut, i;
    const size_t cuts[] = {0, 1, 8, 40, 100};
    char name[128];
    for (i = 0; i < sizeof cuts / sizeof cuts[0]; i++) {
        cut = cuts[i] < good_size ? cuts[i] : good_size - 1;
        snprintf(name, sizeof name, "a state truncated to %lu bytes", (unsigned long)cut);
        bad_bytes(name, good_bytes, cut);
    }
    bad_bytes("a state one byte short", good_bytes, good_size - 1);
    for (i = 0; i < good_size; i += good_size / 13 + 1) {
        memcpy(copy, good_bytes, good_size);
        copy[i] ^= 0x40;
        snprintf(name, sizeof name, "a state with byte %lu flipped", (unsigned long)i);
        bad_bytes(name, copy, good_size);
    }
    memset(copy, 0xff, good_size);
    bad_bytes("a state of 0xff bytes", copy, good_size);
    free(copy);
}

static void all_or_nothing(void) {
    fmi2Component c = reach(INITIALIZATION, 0);
    fmi2ValueReference vr[2] = {GB_VR_BEAM_LENGTH, GB_VR_LOAD_ORDER}, length = GB_VR_BEAM_LENGTH;
    double values[2] = {0.7, 2.5}, got = 0.0;
    fmi2ValueReference ints[2] = {GB_VR_MODES, GB_VR_SOLVER_ESCAPE_REFINEMENT};
    fmi2Integer int_values[2] = {3, 0}, modes = 0;
    expect(f.SetReal(c, vr, 2, values) == fmi2Error && strstr(last_message, "load.order = 2.5") != NULL,
           "fmi2SetReal {beam.length = 0.7, load.order = 2.5}: fmi2Error naming load.order");
    expect(f.GetReal(c, &length, 1, &got) == fmi2OK && got == 0.22, "beam.length is still 0.22 (got %g)", got);
    expect(f.SetReal(c, &length, 1, values) == fmi2Error, "the next fmi2SetReal is refused (error state)");
    f.Reset(c);
    f.SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0);
    f.EnterInitializationMode(c);
    expect(f.SetInteger(c, ints, 2, int_values) == fmi2Error, "fmi2SetInteger {modes = 3, escape_refinement = 0}");
    f.GetInteger(c, ints, 1, &modes);
    expect(modes == 1, "modes is still 1 (got %d)", (int)modes);
    f.FreeInstance(c);
}

static void stop_time(void) {
    fmi2Component c = instantiate();
    double t = 0.0;
    f.SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2True, 0.01);
    f.EnterInitializationMode(c);
    f.ExitInitializationMode(c);
    expect(f.DoStep(c, 0.0, 1e9, fmi2True) == fmi2Error && strstr(last_message, "stop time 0.01") != NULL
           && strstr(last_message, "1000000000") != NULL, "a step past the stop time: fmi2Error naming both times");
    f.GetRealStatus(c, fmi2LastSuccessfulTime, &t);
    expect(t == 0.0, "and the time stays 0");
    f.Reset(c);
    f.SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2True, 0.01);
    f.EnterInitializationMode(c);
    f.ExitInitializationMode(c);
    expect(f.DoStep(c, 0.0, 0.01, fmi2True) == fmi2OK, "a step to the stop time is taken");
    expect(f.DoStep(c, 0.01, DT, fmi2True) == fmi2Error, "a step from the stop time is refused");
    f.FreeInstance(c);
    c = instantiate();
    expect(f.SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2True, NAN) == fmi2Error, "stopTime = NaN is fmi2Error");
    f.Reset(c);
    expect(f.SetupExperiment(c, fmi2False, 0.0, 1.0, fmi2True, 0.5) == fmi2Error, "stopTime < startTime is fmi2Error");
    f.FreeInstance(c);
}

static void instantiation(void) {
    expect(f.Instantiate("x", fmi2CoSimulation, NULL, "", &CALLBACKS, fmi2False, fmi2False) == NULL, "GUID NULL");
    expect(f.Instantiate("x", fmi2ModelExchange, guid, "", &CALLBACKS, fmi2False, fmi2False) == NULL,
           "fmi2ModelExchange is refused");
    expect(f.Instantiate("x", (fmi2Type)7, guid, "", &CALLBACKS, fmi2False, fmi2False) == NULL, "fmuType 7");
    {
        fmi2Component c = f.Instantiate(NULL, fmi2CoSimulation, guid, NULL, NULL, fmi2False, fmi2False);
        expect(c != NULL, "no name, no resource location, no callbacks: instantiated (messages dropped)");
        expect(f.DoStep(c, 0.0, DT, fmi2True) == fmi2Error, "and refuses a call out of order without a logger");
        f.FreeInstance(c);
    }
    f.FreeInstance(NULL);
    expect(f.DoStep(NULL, 0.0, DT, fmi2True) == fmi2Error && f.Reset(NULL) == fmi2Error
           && f.SetReal(NULL, &VR_FD, 0, NULL) == fmi2Error, "calls on a NULL instance are fmi2Error");
}

int main(int argc, char **argv) {
    fmi2Component good;
    if (argc < 3) {
        fprintf(stderr, "usage: %s LIB GUID\n", argv[0]);
        return 2;
    }
    load(argv[1]);
    guid = argv[2];
    good = reach(STEP_COMPLETE, 5);
    f.GetFMUstate(good, &good_state);
    f.SerializedFMUstateSize(good, good_state, &good_size);
    good_bytes = (fmi2Byte *)malloc(good_size);
    f.SerializeFMUstate(good, good_state, good_bytes, good_size);
    step_from(good, good_state, reference_step);
    expect(reference_step[23] != 0.0, "the reference step moves the beam");  /* midspan.deflection */

    state_machine();
    hostile("F_d = NaN", fmi2Error, set_nan);
    hostile("F_d = +inf", fmi2Error, set_inf);
    hostile("F_d = -inf", fmi2Error, set_minus_inf);
    hostile("{F_d = 1.5, source.F0 = NaN}", fmi2Error, set_half_good);
    hostile("valueReference 9999", fmi2Error, set_unknown);
    hostile("valueReference 0xffffffff", fmi2Error, set_huge_vr);
    hostile("an output set", fmi2Error, set_output);
    hostile("a Boolean set as Real", fmi2Error, set_boolean_as_real);
    hostile("a fixed parameter set after initialization", fmi2Error, set_fixed);
    hostile("fmi2SetReal vr = NULL", fmi2Error, set_null_vr);
    hostile("fmi2SetReal value = NULL", fmi2Error, set_null_value);
    hostile("fmi2GetReal vr = NULL", fmi2Error, get_null_vr);
    hostile("fmi2GetReal value = NULL", fmi2Error, get_null_value);
    hostile("fmi2GetReal valueReference 35", fmi2Error, get_unknown);
    hostile("fmi2GetReal of an Integer", fmi2Error, get_integer_as_real);
    hostile("fmi2SetInteger NULL arrays", fmi2Error, set_integer_null);
    hostile("fmi2SetBoolean value = NULL", fmi2Error, set_boolean_null);
    hostile("fmi2SetString", fmi2Error, set_string);
    hostile("fmi2GetString NULL arrays", fmi2Error, get_string_null);
    hostile("doStep of NaN", fmi2Discard, step_nan);
    hostile("doStep of +inf", fmi2Error, step_inf);
    hostile("doStep of -DT", fmi2Discard, step_negative);
    hostile("doStep of 0", fmi2Discard, step_zero);
    hostile("doStep from t = NaN", fmi2Discard, step_nan_time);
    hostile("doStep from a wrong time", fmi2Discard, step_wrong_time);
    hostile("doStep of 1e9 s without a stop time", fmi2Error, step_too_long);
    hostile("fmi2SetFMUstate(NULL)", fmi2Error, set_state_null);
    hostile("fmi2GetFMUstate(NULL)", fmi2Error, get_state_null);
    hostile("fmi2SerializedFMUstateSize size = NULL", fmi2Error, size_null);
    hostile("fmi2SerializeFMUstate into 16 bytes", fmi2Error, serialize_short);
    hostile("fmi2SerializeFMUstate into NULL", fmi2Error, serialize_null);
    hostile("fmi2DeSerializeFMUstate of NULL", fmi2Error, deserialize_null);
    hostile("fmi2SetDebugLogging of an unknown category", fmi2Error, debug_unknown);
    hostile("fmi2SetDebugLogging categories = NULL", fmi2Error, debug_null);
    hostile("fmi2GetStatus value = NULL", fmi2Error, status_null);
    hostile("fmi2ExitInitializationMode when initialized", fmi2Error, exit_twice);
    hostile("fmi2SetupExperiment when initialized", fmi2Error, setup_twice);
    all_or_nothing();
    stop_time();
    states_and_bytes();
    instantiation();

    f.FreeFMUstate(good, &good_state);
    f.FreeInstance(good);
    free(good_bytes);
    printf("%d failed\n", failures);
    return failures == 0 ? 0 : 1;
}
