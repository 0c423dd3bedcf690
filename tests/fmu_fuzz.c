/*
 * A fuzzer and fixed probes for the toolkit's FMU runtime, compiled together with the sources
 * of one exported FMU (its sources/ folder) and AddressSanitizer + UndefinedBehaviorSanitizer:
 *
 *   cc -DFMI_VERSION=2|3 -fsanitize=address,undefined -fno-omit-frame-pointer -I sources \
 *      fmu_fuzz.c sources/(every .c file) -lm
 *
 * Built by tests/test_fmu_fuzz.py and benchmarks/fmu_fuzz.py. Commands:
 *
 *   fuzz SEED N   N random call sequences (each one instance, ME or CS, up to 60 calls with
 *                 random, legal and illegal, arguments, in random order). Checks every status
 *                 against the standard's state machine tracked alongside: a call that is illegal
 *                 in the current mode, on a NULL or freed instance, with an unknown value
 *                 reference, a NULL array, a wrong size or a non-finite value must return
 *                 Error; no call may return anything but OK or Error. Prints
 *                 "sequences S calls C ok K error E violations V steps D" (D: doSteps that
 *                 succeeded) and exits 1 on a violation.
 *   stale KIND    KIND = ME or CS: calls on an instance after FreeInstance return Error.
 *   failstep      (built with -Wl,--wrap=<rk4 symbol> -DRK4_REAL=__real_<sym>
 *                 -DRK4_WRAP=__wrap_<sym>) the RK4 Function fails in the 3rd of 5 substeps of a
 *                 doStep: the step returns Error, the state and time are those before the step,
 *                 and the instance is in the Error mode.
 *   threads       (built with -fsanitize=thread) four threads each create, step and free 300
 *                 instances at once: the registry of live instances is shared by all of them.
 *
 * The model's value references, sizes and token come from the FMU's fmu_model.h.
 */
#include <math.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmu_model.h"
#ifndef FMU_NEV
#define FMU_NEV 0
#endif
#if FMI_VERSION == 2
#include "fmi2Functions.h"
#else
#include "fmi3Functions.h"
#endif

#define S_OK 0
#define S_DISCARD 2 /* doStep of a model whose event ended the simulation */
#define S_ERROR 3
enum { INST = 1, INIT = 2, EVENT = 4, CONT = 8, STEP = 16, TERM = 32, ERR = 64, ANY = 127,
       UNKNOWN = 0 };

static char last_message[4096];
static unsigned long violations;

static void check(int ok, const char *what, long seq, int call) {
    if (ok) return;
    violations++;
    if (violations <= 20)
        fprintf(stderr, "violation: sequence %ld call %d: %s (last message: %s)\n", seq, call,
                what, last_message);
}

/* ------------------------------------------------------------------- random numbers */

static unsigned long long rng_state;
static unsigned long long next_random(void) {
    rng_state ^= rng_state << 13;
    rng_state ^= rng_state >> 7;
    rng_state ^= rng_state << 17;
    return rng_state;
}
static int rnd(int n) { return (int)(next_random() % (unsigned long long)n); }

/* A value: ordinary, zero, huge, tiny, non-finite. */
static double random_value(void) {
    switch (rnd(10)) {
    case 0: return NAN;
    case 1: return rnd(2) ? INFINITY : -INFINITY;
    case 2: return rnd(2) ? 1e300 : -1e300;
    case 3: return 0.0;
    case 4: return 5e-324;
    default: return ((double)rnd(2000001) - 1000000.0) / 1000.0;
    }
}

/* A value reference: mostly valid, sometimes one past the end or huge. */
static unsigned random_vr(int *bad) {
    int k = rnd(12);
    if (k == 0) { *bad = 1; return (unsigned)FMU_NVR; }
    if (k == 1) { *bad = 1; return 0xFFFFFFFFu - (unsigned)rnd(3); }
    return (unsigned)rnd(FMU_NVR);
}

/* A count: mostly right, sometimes off by one or huge (only where the FMU must refuse it
 * before reading: the harness never lies about a buffer the FMU may use). */
static size_t random_count(size_t right, int *bad) {
    switch (rnd(10)) {
    case 0: *bad = 1; return right + 1;
    case 1: if (right > 0) { *bad = 1; return right - 1; } return right;
    case 2: *bad = 1; return (size_t)-1;
    default: return right;
    }
}

/* --------------------------------------------------------------------- logging */

#if FMI_VERSION == 2
static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                   fmi2String category, fmi2String message, ...) {
    (void)env; (void)name; (void)status; (void)category;
    snprintf(last_message, sizeof last_message, "%s", message);
}
static fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};
#else
static void logger(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category,
                   fmi3String message) {
    (void)env; (void)status; (void)category;
    snprintf(last_message, sizeof last_message, "%s", message);
}
#endif

/* ------------------------------------------------------------- version layer */

typedef void *handle_t;

static handle_t instantiate(int me, const char *name, const char *token, int logging) {
#if FMI_VERSION == 2
    return fmi2Instantiate(name, me ? fmi2ModelExchange : fmi2CoSimulation, token, "",
                           &callbacks, fmi2False, logging);
#else
    if (me) return fmi3InstantiateModelExchange(name, token, "", fmi3False, logging, NULL, logger);
    return fmi3InstantiateCoSimulation(name, token, "", fmi3False, logging, fmi3False, fmi3False,
                                       NULL, 0, NULL, logger, NULL);
#endif
}

static void free_instance(handle_t h) {
#if FMI_VERSION == 2
    fmi2FreeInstance(h);
#else
    fmi3FreeInstance(h);
#endif
}

static int get_real(handle_t h, const unsigned *vr, size_t nvr, double *values, size_t nv) {
#if FMI_VERSION == 2
    (void)nv;
    return fmi2GetReal(h, vr, nvr, values);
#else
    return fmi3GetFloat64(h, vr, nvr, values, nv);
#endif
}

static int set_real(handle_t h, const unsigned *vr, size_t nvr, const double *values, size_t nv) {
#if FMI_VERSION == 2
    (void)nv;
    return fmi2SetReal(h, vr, nvr, values);
#else
    return fmi3SetFloat64(h, vr, nvr, values, nv);
#endif
}

static int enter_init(handle_t h, double start, int stop_defined, double stop) {
#if FMI_VERSION == 2
    int s = fmi2SetupExperiment(h, fmi2False, 0.0, start, stop_defined, stop);
    if (s != S_OK) return s;
    return fmi2EnterInitializationMode(h);
#else
    return fmi3EnterInitializationMode(h, fmi3False, 0.0, start, stop_defined, stop);
#endif
}

static int do_step(handle_t h, double t, double dt) {
#if FMI_VERSION == 2
    return fmi2DoStep(h, t, dt, fmi2True);
#else
    fmi3Boolean a, b, c;
    double last;
    return fmi3DoStep(h, t, dt, fmi3True, &a, &b, &c, &last);
#endif
}

#if FMI_VERSION == 2
#define V(name) fmi2##name
#define FMUSTATE fmi2FMUstate
#define GET_FMU_STATE fmi2GetFMUstate
#define SET_FMU_STATE fmi2SetFMUstate
#define FREE_FMU_STATE fmi2FreeFMUstate
#define SERIALIZED_SIZE fmi2SerializedFMUstateSize
#define SERIALIZE fmi2SerializeFMUstate
#define DESERIALIZE fmi2DeSerializeFMUstate
#define GET_DERIVATIVES fmi2GetDerivatives
#define BYTE fmi2Byte
#else
#define V(name) fmi3##name
#define FMUSTATE fmi3FMUState
#define GET_FMU_STATE fmi3GetFMUState
#define SET_FMU_STATE fmi3SetFMUState
#define FREE_FMU_STATE fmi3FreeFMUState
#define SERIALIZED_SIZE fmi3SerializedFMUStateSize
#define SERIALIZE fmi3SerializeFMUState
#define DESERIALIZE fmi3DeserializeFMUState
#define GET_DERIVATIVES fmi3GetContinuousStateDerivatives
#define BYTE fmi3Byte
#endif

/* Modes in which the groups of functions may be called (FMI 2.0 sec. 3.2.3 / 4.2.4, FMI 3.0
 * sec. 3.2 / 4.2); fmi3 reads the continuous states also in Initialization Mode. */
#define M_GET (INIT | EVENT | CONT | STEP | TERM | ERR)
#define M_SET (INST | INIT | EVENT | CONT | STEP)
#define M_ME_READ ((FMI_VERSION == 3 ? INIT : 0) | EVENT | CONT | TERM | ERR)

/* ------------------------------------------------------------------------ the fuzzer */

#define MAX_STATES 4
/* Offset of the doubles (time, startTime, stopTime, step, x, u, p) in a serialized state: magic,
 * token and seven 32-bit words come first (see fmu_core.c). */
#define SERIAL_DOUBLES (8 + 48 + 7 * 4)
#define NX_BUF (FMU_NX + 8)

typedef struct {
    handle_t h;
    int me;
    unsigned mode; /* tracked; UNKNOWN after a restored FMU state of unknown mode */
    double time;
    int time_known; /* 0 after an FMU state was restored */
    FMUSTATE states[MAX_STATES];
    unsigned state_modes[MAX_STATES];
    BYTE bytes[4096];
    size_t nbytes;
    unsigned bytes_mode;
} fuzz_instance;

static unsigned long n_calls, n_ok, n_error, n_steps;

/* Records a status; expect_error: the call was illegal. allowed: modes in which it is legal. */
static int judge(fuzz_instance *f, int status, unsigned allowed, int bad_args, long seq, int k,
                 const char *name) {
    char what[160];
    n_calls++;
    if (status == S_OK) n_ok++;
    else if (status == S_ERROR) n_error++;
    snprintf(what, sizeof what, "%s returned status %d", name, status);
    check(status == S_OK || status == S_ERROR, what, seq, k);
    if (bad_args) {
        snprintf(what, sizeof what, "%s with illegal arguments was not refused", name);
        check(status == S_ERROR, what, seq, k);
    }
    if (f->mode != UNKNOWN && !(f->mode & allowed)) {
        snprintf(what, sizeof what, "%s is illegal in mode %u but returned %d", name, f->mode,
                 status);
        check(status == S_ERROR, what, seq, k);
    }
    return status == S_OK;
}

/* The values that are set, never calculated (time, states, inputs, parameters, the step) are
 * always finite: setters refuse non-finite values and a failed step restores the state, so an
 * FMU state restored from any bytes must hold finite values too. */
static void check_finite(fuzz_instance *f, long seq, int k) {
    unsigned vr[FMU_NVR];
    double values[FMU_NVR];
    size_t n = 0;
    unsigned i;
    if (f->h == NULL) return;
    for (i = 0; i < (unsigned)FMU_NVR; i++) {
#ifdef FMU_VR_FIRST_DERIVATIVE
        if (i >= FMU_VR_FIRST_DERIVATIVE && i < FMU_VR_FIRST_DERIVATIVE + FMU_NX) continue;
#endif
#ifdef FMU_VR_FIRST_OUTPUT
        if (i >= FMU_VR_FIRST_OUTPUT && i < FMU_VR_FIRST_OUTPUT + FMU_NY) continue;
#endif
#ifdef FMU_VR_FIRST_EVENT_INDICATOR
        if (i >= FMU_VR_FIRST_EVENT_INDICATOR) continue; /* calculated, the last role */
#endif
        vr[n++] = i;
    }
    if (get_real(f->h, vr, n, values, n) != S_OK) return; /* a mode without getters */
    for (i = 0; i < n; i++) {
        char what[120];
        snprintf(what, sizeof what, "value reference %u is %g after restoring an FMU state",
                 vr[i], values[i]);
        check(isfinite(values[i]), what, seq, k);
    }
}

static void fuzz_sequence(long seq) {
    fuzz_instance f;
    int k, ncalls = 1 + rnd(60);
    memset(&f, 0, sizeof f);
    f.me = FMU_SAMPLED ? 0 : rnd(2);
    /* Instantiation: sometimes with a bad token or name, which must give NULL. */
    switch (rnd(20)) {
    case 0:
        check(instantiate(f.me, "fuzz", "{not-the-token}", 0) == NULL, "bad token accepted",
              seq, -1);
        return;
    case 1:
        check(instantiate(f.me, rnd(2) ? "" : NULL, FMU_INSTANTIATION_TOKEN, 0) == NULL,
              "empty instance name accepted", seq, -1);
        return;
    default: break;
    }
    f.h = instantiate(f.me, "fuzz", FMU_INSTANTIATION_TOKEN, rnd(4) == 0);
    check(f.h != NULL, "instantiate failed", seq, -1);
    if (!f.h) return;
    f.mode = INST;
    /* Half of the sequences start with a legal initialization, so that the running modes
     * (Step, Continuous-Time) are reached and fuzzed as often as the early ones. */
    if (rnd(2)) {
        judge(&f, enter_init(f.h, 0.0, rnd(2), 100.0), INST, 0, seq, -1, "EnterInitialization");
        f.mode = INIT;
        judge(&f, V(ExitInitializationMode)(f.h), INIT, 0, seq, -1, "ExitInitializationMode");
        f.mode = f.me ? EVENT : STEP;
        f.time = 0.0;
        f.time_known = 1;
        if (f.me) {
            judge(&f, V(EnterContinuousTimeMode)(f.h), EVENT, 0, seq, -1,
                  "EnterContinuousTimeMode");
            f.mode = CONT;
        }
    }
    for (k = 0; k < ncalls; k++) {
        unsigned vr[8];
        double values[8], x[NX_BUF];
        size_t nvr, n;
        int bad = 0, s, i, op = rnd(22);
        if (!f.me && rnd(4) == 0) op = 8; /* Co-Simulation: step more often */
        for (i = 0; i < 8; i++) values[i] = 0.0;
        for (i = 0; i < NX_BUF; i++) x[i] = 0.0;
        switch (op) {
        case 0: { /* enter initialization */
            double start = rnd(8) ? (double)rnd(3) : random_value();
            int stop_defined = rnd(2);
            double stop = stop_defined ? (rnd(6) ? start + 1.0 + rnd(20) : random_value()) : 0.0;
            bad = !isfinite(start) || (stop_defined && !(stop >= start));
            s = enter_init(f.h, start, stop_defined, stop);
            if (judge(&f, s, INST, bad, seq, k, "EnterInitializationMode")) {
                f.mode = INIT;
                f.time = start;
                f.time_known = 1;
            }
            break;
        }
        case 1:
            s = V(ExitInitializationMode)(f.h);
            if (judge(&f, s, INIT, 0, seq, k, "ExitInitializationMode"))
                f.mode = f.me ? EVENT : STEP;
            break;
        case 2:
            s = V(EnterContinuousTimeMode)(f.h);
            if (judge(&f, s, f.me ? EVENT : 0, 0, seq, k, "EnterContinuousTimeMode"))
                f.mode = CONT;
            break;
        case 3:
#if FMI_VERSION == 2
            s = fmi2EnterEventMode(f.h);
            if (judge(&f, s, f.me ? (EVENT | CONT) : 0, 0, seq, k, "EnterEventMode"))
#else
            s = fmi3EnterEventMode(f.h);
            if (judge(&f, s, f.me ? CONT : 0, 0, seq, k, "EnterEventMode"))
#endif
                f.mode = EVENT;
            break;
        case 4:
            s = V(Terminate)(f.h);
            if (judge(&f, s, EVENT | CONT | STEP, 0, seq, k, "Terminate")) f.mode = TERM;
            break;
        case 5:
            if (rnd(3)) break; /* rarer */
            s = V(Reset)(f.h);
            if (judge(&f, s, ANY, 0, seq, k, "Reset")) f.mode = INST;
            break;
        case 6: /* get */
        case 7: { /* set */
            nvr = (size_t)rnd(6);
            for (i = 0; i < (int)nvr; i++) {
                vr[i] = random_vr(&bad);
                values[i] = op == 7 ? (rnd(3) ? (double)rnd(5) * 0.01 + 0.001 : random_value())
                                    : 0.0;
                if (op == 7 && !isfinite(values[i])) bad = 1;
            }
            n = random_count(nvr, &bad);
            if (FMI_VERSION == 2 && n != nvr) {
                /* FMI 2.0 has no separate count of values: only a NULL array is wrong. */
                bad = 0;
                for (i = 0; i < (int)nvr; i++)
                    if (vr[i] >= (unsigned)FMU_NVR || (op == 7 && !isfinite(values[i])))
                        bad = 1;
                n = nvr;
            }
            if (n > 8 && n != (size_t)-1) n = (size_t)-1; /* never longer than the buffers */
            if (n == (size_t)-1) {
                /* a huge count: FMI 3 refuses nValues != nValueReferences before reading */
                if (FMI_VERSION == 2) n = nvr;
                else bad = 1;
            }
            if (rnd(15) == 0 && nvr > 0) {
                bad = 1;
                s = op == 6 ? get_real(f.h, NULL, nvr, values, n)
                            : set_real(f.h, vr, nvr, NULL, n);
            } else {
                s = op == 6 ? get_real(f.h, vr, nvr, values, n)
                            : set_real(f.h, vr, nvr, values, n);
            }
            judge(&f, s, op == 6 ? M_GET : M_SET, bad, seq, k, op == 6 ? "GetReal" : "SetReal");
            break;
        }
        case 8: { /* step */
            double t = rnd(6) ? f.time : random_value();
            double h = rnd(6) ? 1e-3 * (1 + rnd(20)) : random_value();
            bad = !(isfinite(h) && h > 0) || !isfinite(t) ||
                  (f.time_known && fabs(t - f.time) > 1e-6 * fmax(1.0, fabs(f.time)));
            s = do_step(f.h, t, h);
            if (s == S_DISCARD) { /* an event of the model ended the simulation there */
                n_calls++;
                check(!bad && !f.me && (f.mode == UNKNOWN || (f.mode & STEP)),
                      "DoStep returned discard for an illegal call", seq, k);
                f.time_known = 0;
                break;
            }
            if (judge(&f, s, f.me ? 0 : STEP, bad, seq, k, "DoStep")) {
                n_steps++;
                f.time = t + h;
                f.time_known = 1;
            }
            else if (strstr(last_message, "became") || strstr(last_message, "evaluating"))
                f.mode = ERR; /* a failed step (a state became non-finite) */
            break;
        }
        case 9: { /* ME: time and states */
            double t = rnd(4) ? f.time + 0.01 : random_value();
            bad = !isfinite(t);
            s = V(SetTime)(f.h, t);
            judge(&f, s, f.me ? (EVENT | CONT) : 0, bad, seq, k, "SetTime");
            break;
        }
        case 10:
            n = random_count(FMU_NX, &bad);
            for (i = 0; i < NX_BUF; i++) x[i] = rnd(5) ? 0.1 * i : random_value();
            for (i = 0; i < FMU_NX; i++)
                if (!isfinite(x[i])) bad = 1;
            if (n > NX_BUF && n != (size_t)-1) n = FMU_NX + 1;
            s = V(SetContinuousStates)(f.h, rnd(12) ? x : (bad = 1, NULL), n);
            if (FMU_NX == 0 && n == 0) bad = 0;
            judge(&f, s, f.me ? CONT : 0, bad, seq, k, "SetContinuousStates");
            break;
        case 11:
        case 12:
        case 13: {
            const char *name = op == 11 ? "GetDerivatives"
                               : op == 12 ? "GetContinuousStates" : "GetNominals";
            unsigned allowed = f.me ? M_ME_READ : 0;
            n = random_count(FMU_NX, &bad);
            if (n > NX_BUF && n != (size_t)-1) n = FMU_NX + 1;
            if (rnd(12) == 0 && n > 0) {
                bad = 1;
                s = op == 11 ? GET_DERIVATIVES(f.h, NULL, n)
                    : op == 12 ? V(GetContinuousStates)(f.h, NULL, n)
                               : V(GetNominalsOfContinuousStates)(f.h, NULL, n);
            } else {
                s = op == 11 ? GET_DERIVATIVES(f.h, x, n)
                    : op == 12 ? V(GetContinuousStates)(f.h, x, n)
                               : V(GetNominalsOfContinuousStates)(f.h, x, n);
            }
            if (op == 13 && FMI_VERSION == 2) allowed |= f.me ? INST : 0;
            if (op == 11 && !bad && s == S_ERROR && strstr(last_message, "evaluating"))
                break; /* the model failed on the values set: allowed */
            judge(&f, s, allowed, bad, seq, k, name);
            break;
        }
        case 14: { /* FMU state: get into a slot (new or reuse), set, free */
            int slot = rnd(MAX_STATES), what = rnd(4);
            FMUSTATE garbage = (FMUSTATE)&f; /* not a state of the FMU */
            if (what == 0) {
                s = GET_FMU_STATE(f.h, &f.states[slot]);
                if (judge(&f, s, ANY, 0, seq, k, "GetFMUState")) f.state_modes[slot] = f.mode;
            } else if (what == 1) {
                FMUSTATE st = rnd(8) ? f.states[slot] : garbage;
                bad = st == NULL || st == garbage;
                s = SET_FMU_STATE(f.h, st);
                if (judge(&f, s, ANY, bad, seq, k, "SetFMUState")) {
                    f.mode = f.state_modes[slot];
                    f.time_known = 0;
                    check_finite(&f, seq, k);
                }
            } else if (what == 2) {
                if (rnd(8) == 0) {
                    FMUSTATE g = garbage;
                    s = FREE_FMU_STATE(f.h, &g);
                    judge(&f, s, ANY, 1, seq, k, "FreeFMUState(foreign)");
                } else {
                    s = FREE_FMU_STATE(f.h, &f.states[slot]);
                    judge(&f, s, ANY, 0, seq, k, "FreeFMUState");
                }
            } else {
                s = GET_FMU_STATE(f.h, NULL);
                judge(&f, s, ANY, 1, seq, k, "GetFMUState(NULL)");
            }
            break;
        }
        case 15: { /* serialize a slot, maybe flip a byte, deserialize into a slot */
            int slot = rnd(MAX_STATES);
            size_t size = 0;
            s = SERIALIZED_SIZE(f.h, f.states[slot], rnd(10) ? &size : NULL);
            if (!judge(&f, s, ANY, f.states[slot] == NULL, seq, k, "SerializedFMUStateSize"))
                break;
            if (size > sizeof f.bytes) {
                check(0, "serialized size larger than 4096", seq, k);
                break;
            }
            n = rnd(6) ? size : (size_t)rnd((int)size + 1);
            s = SERIALIZE(f.h, f.states[slot], f.bytes, n);
            if (!judge(&f, s, ANY, n < size, seq, k, "SerializeFMUState")) break;
            f.nbytes = size;
            f.bytes_mode = f.state_modes[slot];
            if (rnd(4) == 0) { /* corrupt a byte */
                f.bytes[rnd((int)size)] ^= (BYTE)(1 + rnd(255));
                f.bytes_mode = UNKNOWN;
            } else if (rnd(3) == 0 && size >= SERIAL_DOUBLES + 8) { /* or one of the doubles */
                double d = random_value();
                int slots = (int)((size - SERIAL_DOUBLES) / 8);
                memcpy(f.bytes + SERIAL_DOUBLES + 8 * rnd(slots), &d, sizeof d);
                f.bytes_mode = UNKNOWN;
            }
            slot = rnd(MAX_STATES);
            n = rnd(8) ? f.nbytes : (rnd(2) ? (size_t)-1 : f.nbytes - 1);
            s = DESERIALIZE(f.h, f.bytes, n, &f.states[slot]);
            if (!judge(&f, s, ANY, n != f.nbytes, seq, k, "DeserializeFMUState")) break;
            f.state_modes[slot] = f.bytes_mode;
            if (rnd(2)) { /* restore it at once: the bytes may be corrupt */
                s = SET_FMU_STATE(f.h, f.states[slot]);
                if (judge(&f, s, ANY, 0, seq, k, "SetFMUState(deserialized)")) {
                    f.mode = f.bytes_mode;
                    f.time_known = 0;
                    check_finite(&f, seq, k);
                }
            }
            break;
        }
        case 16: { /* directional / adjoint derivatives */
            unsigned unknowns[4], knowns[4];
            double seed[4] = {1, 0.5, -1, 2}, sens[4];
            size_t nu = (size_t)rnd(4), nk = (size_t)rnd(4);
            for (i = 0; i < (int)nu; i++) unknowns[i] = random_vr(&bad);
            for (i = 0; i < (int)nk; i++) knowns[i] = random_vr(&bad);
#if FMI_VERSION == 2
            s = fmi2GetDirectionalDerivative(f.h, unknowns, nu, knowns, nk, seed, sens);
#else
            if (rnd(2))
                s = fmi3GetDirectionalDerivative(f.h, unknowns, nu, knowns, nk, seed, nk, sens,
                                                 nu);
            else
                s = fmi3GetAdjointDerivative(f.h, unknowns, nu, knowns, nk, seed, nu, sens, nk);
#endif
            judge(&f, s, INIT | EVENT | CONT | STEP | TERM | ERR, bad, seq, k,
                  "GetDirectionalDerivative");
            break;
        }
        case 17: { /* variables of other types */
            int ivalue[4];
            nvr = (size_t)rnd(3);
            for (i = 0; i < (int)nvr; i++) vr[i] = random_vr(&bad);
            if (nvr > 0) bad = 1; /* the FMU has Float64 variables only */
#if FMI_VERSION == 2
            s = rnd(2) ? fmi2GetInteger(f.h, vr, nvr, ivalue)
                       : fmi2SetInteger(f.h, vr, nvr, ivalue);
#else
            s = rnd(2) ? fmi3GetInt32(f.h, vr, nvr, ivalue, nvr)
                       : fmi3SetInt32(f.h, vr, nvr, ivalue, nvr);
#endif
            judge(&f, s, ANY, bad, seq, k, "Get/SetInteger");
            break;
        }
        case 18: { /* debug logging with good, unknown and NULL categories */
            const char *cats[3] = {"logCalls", rnd(4) ? "logStatusError" : "noSuchCategory",
                                   rnd(6) ? "logCalls" : NULL};
            n = (size_t)rnd(4);
            bad = (n >= 2 && strcmp(cats[1], "noSuchCategory") == 0) ||
                  (n == 3 && cats[2] == NULL);
            s = V(SetDebugLogging)(f.h, rnd(2), n, rnd(15) || n == 0 ? cats : (bad = 1, NULL));
            judge(&f, s, ANY, bad, seq, k, "SetDebugLogging");
            break;
        }
        case 19: { /* event iteration and integrator step */
#if FMI_VERSION == 2
            fmi2EventInfo info;
            fmi2Boolean a, b;
            if (rnd(2)) {
                s = fmi2NewDiscreteStates(f.h, rnd(10) ? &info : (bad = 1, NULL));
                judge(&f, s, f.me ? EVENT : 0, bad, seq, k, "NewDiscreteStates");
            } else {
                s = fmi2CompletedIntegratorStep(f.h, fmi2True, &a, rnd(10) ? &b : (bad = 1, NULL));
                judge(&f, s, f.me ? CONT : 0, bad, seq, k, "CompletedIntegratorStep");
            }
#else
            fmi3Boolean a, b, c, d, e, g;
            double next;
            if (rnd(2)) {
                s = fmi3UpdateDiscreteStates(f.h, &a, &b, &c, &d, &e, &next);
                judge(&f, s, EVENT, 0, seq, k, "UpdateDiscreteStates");
            } else {
                s = fmi3CompletedIntegratorStep(f.h, fmi3True, &a, rnd(10) ? &g : (bad = 1, NULL));
                judge(&f, s, f.me ? CONT : 0, bad, seq, k, "CompletedIntegratorStep");
            }
#endif
            break;
        }
        case 20: { /* event indicators: FMU_NEV of them (none for a model without events) */
            n = rnd(3) ? FMU_NEV : (size_t)rnd(3);
            bad = n != FMU_NEV;
            s = V(GetEventIndicators)(f.h, x, n);
            judge(&f, s, f.me ? M_ME_READ : 0, bad, seq, k, "GetEventIndicators");
            break;
        }
        default: { /* status / counts */
#if FMI_VERSION == 2
            fmi2Status st;
            fmi2StatusKind kind = (fmi2StatusKind)rnd(5);
            bad = kind != fmi2DoStepStatus;
            s = fmi2GetStatus(f.h, kind, &st);
            judge(&f, s, f.me ? 0 : (STEP | TERM | ERR), bad, seq, k, "GetStatus");
#else
            size_t count = 0;
            if (rnd(2)) {
                s = fmi3GetNumberOfContinuousStates(f.h, rnd(10) ? &count : (bad = 1, NULL));
                if (judge(&f, s, ANY, bad, seq, k, "GetNumberOfContinuousStates"))
                    check(count == FMU_NX, "wrong number of continuous states", seq, k);
            } else { /* the ModelStructure of a random variable */
                size_t dep_element[FMU_NVR + 2], ind_element[FMU_NVR + 2];
                unsigned independents[FMU_NVR + 2];
                fmi3DependencyKind kinds[FMU_NVR + 2];
                unsigned dependent = random_vr(&bad);
                s = fmi3GetNumberOfVariableDependencies(f.h, dependent, &count);
                judge(&f, s, ANY, bad, seq, k, "GetNumberOfVariableDependencies");
                if (s != S_OK) break;
                check(count <= FMU_NVR, "more dependencies than variables", seq, k);
                n = random_count(count, &bad);
                if (n > count + 1) n = count + 1;
                s = fmi3GetVariableDependencies(f.h, dependent, dep_element, independents,
                                                ind_element, rnd(10) ? kinds : (bad = 1, NULL),
                                                n);
                if (n == 0) bad = 0;
                judge(&f, s, ANY, bad, seq, k, "GetVariableDependencies");
                for (i = 0; s == S_OK && i < (int)n; i++)
                    check(independents[i] < (unsigned)FMU_NVR, "dependency out of range", seq, k);
            }
#endif
            break;
        }
        }
    }
    for (k = 0; k < MAX_STATES; k++)
        if (f.states[k] && rnd(2)) FREE_FMU_STATE(f.h, &f.states[k]);
    free_instance(f.h); /* frees the remaining FMU states too */
    /* The freed handle and NULL are refused. */
    {
        double v = 0;
        unsigned vr0 = 0;
        handle_t stale = rnd(2) ? f.h : NULL;
        judge(&f, get_real(stale, &vr0, 1, &v, 1), ANY, 1, seq, ncalls, "GetReal(freed)");
        judge(&f, do_step(stale, 0.0, 1e-3), ANY, 1, seq, ncalls + 1, "DoStep(freed)");
        free_instance(stale); /* a second free does nothing */
    }
}

/* ------------------------------------------------------------------ fixed probes */

static int stale_probe(int me) {
    unsigned vr0 = 0;
    double v = 0;
    handle_t h = instantiate(me, "stale", FMU_INSTANTIATION_TOKEN, 0);
    handle_t other = instantiate(me, "other", FMU_INSTANTIATION_TOKEN, 0);
    int failures = 0;
    if (!h || !other) return 2;
    free_instance(h);
    failures += get_real(h, &vr0, 1, &v, 1) != S_ERROR;
    failures += set_real(h, &vr0, 0, &v, 0) != S_ERROR;
    failures += enter_init(h, 0.0, 0, 0.0) != S_ERROR;
    failures += V(Reset)(h) != S_ERROR;
    free_instance(h); /* freeing twice does nothing */
    failures += get_real(other, &vr0, 1, &v, 1) != S_ERROR; /* Instantiated: not allowed */
    failures += enter_init(other, 0.0, 0, 0.0) != S_OK;     /* the other one still works */
    free_instance(other);
    printf("stale probe: %d failures\n", failures);
    return failures != 0;
}

#ifdef RK4_WRAP
static int rk4_calls, rk4_fail_at;
int RK4_REAL(const casadi_real **arg, casadi_real **res, casadi_int *iw, casadi_real *w, int mem);
int RK4_WRAP(const casadi_real **arg, casadi_real **res, casadi_int *iw, casadi_real *w, int mem) {
    if (++rk4_calls == rk4_fail_at) return 1;
    return RK4_REAL(arg, res, iw, w, mem);
}

static int failstep_probe(void) {
    unsigned vrs[FMU_NX + 1];
    double before[FMU_NX + 1], after[FMU_NX + 1];
    int i, failures = 0, s;
    handle_t h = instantiate(0, "failstep", FMU_INSTANTIATION_TOKEN, 0);
    if (!h) return 2;
    for (i = 0; i <= FMU_NX; i++) vrs[i] = (unsigned)i; /* time and the states */
    for (i = 0; i < FMU_NX; i++) before[i] = 0.5; /* a state that moves */
    if (FMU_NX > 0 && set_real(h, vrs + 1, FMU_NX, before, FMU_NX) != S_OK) return 2;
    if (enter_init(h, 0.0, 0, 0.0) != S_OK || V(ExitInitializationMode)(h) != S_OK) return 2;
    if (do_step(h, 0.0, FMU_DEFAULT_STEP) != S_OK) return 2;
    get_real(h, vrs, FMU_NX + 1, before, FMU_NX + 1);
    rk4_calls = 0;
    rk4_fail_at = 3; /* the third of five substeps */
    s = do_step(h, before[0], 5 * FMU_DEFAULT_STEP);
    failures += s != S_ERROR;
    failures += get_real(h, vrs, FMU_NX + 1, after, FMU_NX + 1) != S_OK;
    for (i = 0; i <= FMU_NX; i++) failures += after[i] != before[i];
    rk4_fail_at = 0;
    failures += do_step(h, before[0], FMU_DEFAULT_STEP) != S_ERROR; /* Error mode */
    failures += strstr(last_message, "illegal call in Error") == NULL;
#if FMI_VERSION == 2
    {
        fmi2Status st = fmi2OK;
        failures += fmi2GetStatus(h, fmi2DoStepStatus, &st) != S_OK || st != fmi2Error;
    }
#endif
    failures += V(Reset)(h) != S_OK;
    failures += enter_init(h, 0.0, 0, 0.0) != S_OK;
    free_instance(h);
    printf("failstep probe: status %d, %d failures\n", s, failures);
    return failures != 0;
}
#endif

/* One thread's instances: each is created, initialized, stepped and freed; every call must
 * succeed while other threads add and remove theirs from the registry. */
static void *thread_cycles(void *arg) {
    int k;
    long failures = 0;
    (void)arg;
    for (k = 0; k < 300; k++) {
        handle_t h = instantiate(k % 2 && !FMU_SAMPLED, "thread", FMU_INSTANTIATION_TOKEN, 0);
        if (!h) return (void *)1;
        failures += enter_init(h, 0.0, 0, 0.0) != S_OK;
        failures += V(ExitInitializationMode)(h) != S_OK;
        if (!(k % 2 && !FMU_SAMPLED)) failures += do_step(h, 0.0, FMU_DEFAULT_STEP) != S_OK;
        failures += V(Terminate)(h) != S_OK;
        free_instance(h);
    }
    return (void *)failures;
}

static int threads_probe(void) {
    pthread_t threads[4];
    void *result;
    long failures = 0;
    int i;
    for (i = 0; i < 4; i++)
        if (pthread_create(&threads[i], NULL, thread_cycles, NULL) != 0) return 2;
    for (i = 0; i < 4; i++) {
        pthread_join(threads[i], &result);
        failures += (long)result;
    }
    printf("threads probe: %ld failures\n", failures);
    return failures != 0;
}

int main(int argc, char **argv) {
    if (argc >= 4 && strcmp(argv[1], "fuzz") == 0) {
        long seq, n = atol(argv[3]);
        rng_state = 0x9E3779B97F4A7C15ULL ^ (unsigned long long)atol(argv[2]);
        if (!rng_state) rng_state = 1;
        for (seq = 0; seq < n; seq++) fuzz_sequence(seq);
        printf("sequences %ld calls %lu ok %lu error %lu violations %lu steps %lu\n", n,
               n_calls, n_ok, n_error, violations, n_steps);
        return violations != 0;
    }
    if (argc >= 3 && strcmp(argv[1], "stale") == 0) return stale_probe(strcmp(argv[2], "ME") == 0);
    if (argc >= 2 && strcmp(argv[1], "threads") == 0) return threads_probe();
#ifdef RK4_WRAP
    if (argc >= 2 && strcmp(argv[1], "failstep") == 0) return failstep_probe();
#endif
    fprintf(stderr, "usage: %s fuzz SEED N | stale ME|CS | failstep | threads\n", argv[0]);
    return 2;
}
