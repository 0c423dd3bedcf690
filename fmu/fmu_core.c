/*
 * Core of the toolkit's FMI runtime (see fmu_core.h and README.md).
 *
 * The model enters only through the generated header fmu_model.h: sizes, value-reference layout,
 * start values, bounds, ModelStructure tables and the names of the casadi-generated Functions
 *   dynamics (t, x, u, p) -> xdot            continuous system, Model Exchange
 *   output   (t, x, u, p) -> y               continuous system
 *   rk4      (t, x, u, p, h) -> x_next       continuous system, one classic RK4 step, Co-Simulation
 *   dynamics (t, x, u, p) -> (x_next, y)     sampled system (FMU_SAMPLED), one sample
 *   fwd      (t, x, u, p, dx, du, dp) -> (d dynamics, dy)          forward-mode AD
 *   adj      (t, x, u, p, dynamics_bar, y_bar) -> (x_bar, u_bar, p_bar)  reverse-mode AD
 * and for a model with events (p: the parameters, then the relations' modes)
 *   events   (t, x, u, p) -> g               the event indicators
 *   reset    (t, x, u, p, fired) -> x_plus   the states after the events that fired
 *   solver   the variable-step driver of toolkit/drivers/ode.c (sources/<id>_solver.c),
 *            Co-Simulation
 */
#include "fmu_core.h"
#include "fmu_model.h"

#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#if defined(_WIN32)
#include <windows.h>
static SRWLOCK registry_lock = SRWLOCK_INIT;
#define REGISTRY_LOCK() AcquireSRWLockExclusive(&registry_lock)
#define REGISTRY_UNLOCK() ReleaseSRWLockExclusive(&registry_lock)
#else
#include <pthread.h>
static pthread_mutex_t registry_lock = PTHREAD_MUTEX_INITIALIZER;
#define REGISTRY_LOCK() pthread_mutex_lock(&registry_lock)
#define REGISTRY_UNLOCK() pthread_mutex_unlock(&registry_lock)
#endif

/* C has no zero-length arrays: a model without inputs still gets one (unused) element. */
#define ALLOC(n) ((n) > 0 ? (n) : 1)

#define INSTANCE_MAGIC 0x544B494EUL /* "TKIN" */
#define SNAPSHOT_MAGIC 0x544B5354UL /* "TKST" */
#define MESSAGE_SIZE 2048
#define SERIAL_MAGIC "TKFMUST"
#define SERIAL_FORMAT 1u
#define TOKEN_FIELD 48
/* A communication point within this relative distance of the FMU's time is the same time. */
#define TIME_TOLERANCE 1e-9
/* Largest number of RK4 steps (or samples) one doStep may take: a guard against a typo that
 * would otherwise hang the importer. */
#define MAX_SUBSTEPS 1000000000.0

/* A model without events has no event indicators (fmu_model.h of such a model defines none of
 * the event macros). With events: FMU_NEV indicators (the model's events, then one switching
 * function per relation: the last FMU_NREL), FMU_EVENT_DIRECTION (-1 falling, 1 rising, 0
 * both), FMU_EVENT_TERMINATE, FMU_RELATION_STRICT, and the Functions FMU_FN_EVENTS
 * (t, x, u, p_ext) -> g and FMU_FN_RESET (t, x, u, p_ext, fired) -> x_plus; p_ext is the
 * parameters followed by the relations' modes (0 or 1, locked between events). */
#ifndef FMU_NEV
#define FMU_NEV 0
#endif
#ifndef FMU_NREL
#define FMU_NREL 0
#endif
/* Co-Simulation of a model with events: the variable-step solver of toolkit/drivers/ode.c,
 * compiled into the FMU from the same template (sources/<id>_solver.c), entry FMU_FN_SOLVER,
 * method FMU_SOLVER_METHOD (0 dopri5, 1 rodas4), tolerances FMU_SOLVER_RTOL / _ATOL. */
#ifdef FMU_FN_SOLVER
#define FMU_EVENTS_IN_CS 1
#else
#define FMU_EVENTS_IN_CS 0
#endif
/* Event iterations at one instant before the FMU calls it chattering (as the solvers). */
#define EVENT_ITERATIONS 50
/* Model Exchange: ZENO_COUNT successive event instants each closer than ZENO_INTERVAL [s] to
 * the one before are a Zeno point (the events accumulate) and end the simulation, the rule of
 * toolkit.solvers (SolverSettings.min_event_interval). */
#define ZENO_COUNT 5
#define ZENO_INTERVAL 1e-9

/* Everything an FMU state snapshot holds: the values that define the instance's behaviour. */
typedef struct {
    unsigned mode;
    int stop_time_defined;
    double time;
    double start_time;
    double stop_time;
    double step; /* fixed_step (continuous) or sample time (sampled) [s] */
    double x[ALLOC(FMU_NX)];
    double u[ALLOC(FMU_NU)];
    double p[ALLOC(FMU_NP + FMU_NREL)]; /* the parameters, then the relations' modes */
    /* The event indicators at the last accepted point (the end of the last completed
     * integrator step, or just after the last event), as the crossings are judged against. */
    double g_prev[ALLOC(FMU_NEV)];
    /* 1 where g_prev is not a value but the side an indicator left zero to at its last event
     * (+-1e-300, the side rule): the indicator may still be on the other side by round-off */
    double side_ref[ALLOC(FMU_NEV)];
    int terminated; /* Co-Simulation: an event ended the run (at time) */
    double last_event_time; /* Model Exchange: the last instant an event fired */
    int close_events;       /* successive instants closer than ZENO_INTERVAL to the one before */
} fmu_values;

typedef struct fmu_snapshot {
    unsigned long magic;
    struct fmu_snapshot *next;
    fmu_interface kind;
    fmu_values values;
} fmu_snapshot;

struct fmu_instance {
    unsigned long magic;
    char *name;
    fmu_interface kind;
    int fmi_version;
    fmu_logger logger;
    void *environment;
    unsigned log_mask;
    fmu_values v;
    /* Caches of the last evaluation; cleared by every change of t, x, u, p. */
    int dynamics_valid;
    int output_valid;
    int indicators_valid;
    double g[ALLOC(FMU_NEV)]; /* the event indicators at (t, x, u, p) */
    double g_before[ALLOC(FMU_NEV)], g_side[ALLOC(FMU_NEV)], fired[ALLOC(FMU_NEV)];
    double was_above[ALLOC(FMU_NEV)], x_after[ALLOC(FMU_NX)];
    double dynamics[ALLOC(FMU_NX)]; /* xdot, or x_next for a sampled system */
    double y[ALLOC(FMU_NY)];
    fmu_snapshot *snapshots;
    /* casadi work memory and AD scratch */
    const double *arg[FMU_SZ_ARG];
    double *res[FMU_SZ_RES];
    casadi_int iw[FMU_SZ_IW];
    double w[FMU_SZ_W];
    double seed_x[ALLOC(FMU_NX)], seed_u[ALLOC(FMU_NU)], seed_p[ALLOC(FMU_NP)];
    double out_dynamics[ALLOC(FMU_NX)], out_y[ALLOC(FMU_NY)];
    double bar_x[ALLOC(FMU_NX)], bar_u[ALLOC(FMU_NU)], bar_p[ALLOC(FMU_NP)];
    double x_step_start[ALLOC(FMU_NX)], x_scratch[ALLOC(FMU_NX)];
    char message[MESSAGE_SIZE];
    struct fmu_instance *next_live; /* the registry of live instances */
};

/* The registry of live instances: fmu_is_instance compares a handle against these pointers
 * and never dereferences a pointer that is not in it, so a freed (or foreign) handle is refused
 * without reading freed memory. The only global mutable state; guarded by registry_lock, so
 * instances may be created, used and freed in several threads. */
static fmu_instance *live_instances;

static void register_instance(fmu_instance *inst) {
    REGISTRY_LOCK();
    inst->next_live = live_instances;
    live_instances = inst;
    REGISTRY_UNLOCK();
}

/* Removes inst from the registry; 1 if it was there. */
static int unregister_instance(const fmu_instance *inst) {
    fmu_instance **link;
    int found = 0;
    REGISTRY_LOCK();
    for (link = &live_instances; *link; link = &(*link)->next_live) {
        if (*link == inst) {
            *link = inst->next_live;
            found = 1;
            break;
        }
    }
    REGISTRY_UNLOCK();
    return found;
}

static const double state_start[ALLOC(FMU_NX)] = FMU_STATE_START;
static const double input_start[ALLOC(FMU_NU)] = FMU_INPUT_START;
static const double parameter_start[ALLOC(FMU_NP)] = FMU_PARAMETER_START;
static const double state_min[ALLOC(FMU_NX)] = FMU_STATE_MIN;
static const double state_max[ALLOC(FMU_NX)] = FMU_STATE_MAX;
static const double input_min[ALLOC(FMU_NU)] = FMU_INPUT_MIN;
static const double input_max[ALLOC(FMU_NU)] = FMU_INPUT_MAX;
static const double parameter_min[ALLOC(FMU_NP)] = FMU_PARAMETER_MIN;
static const double parameter_max[ALLOC(FMU_NP)] = FMU_PARAMETER_MAX;
static const char *const variable_names[FMU_NVR] = FMU_VARIABLE_NAMES;
static const int dependency_count[FMU_NVR] = FMU_DEPENDENCY_COUNT;
static const int dependency_offset[FMU_NVR + 1] = FMU_DEPENDENCY_OFFSET;
static const unsigned dependency_list[] = FMU_DEPENDENCY_LIST;
static const int initial_dependency_count[FMU_NVR] = FMU_INITIAL_DEPENDENCY_COUNT;
static const int initial_dependency_offset[FMU_NVR + 1] = FMU_INITIAL_DEPENDENCY_OFFSET;
static const unsigned initial_dependency_list[] = FMU_INITIAL_DEPENDENCY_LIST;

/* What a variable of each role is, for "... is <phrase> and cannot be set". */
static const char *const role_phrases[] = {
    "the independent variable (set by the importer's time functions)", "a state", "a state "
    "derivative (calculated)", "an input", "an output (calculated)", "a parameter",
    "the fixed step", "the constant sample time", "an event indicator (calculated)"};

/* ============================================================================= logging */

static const char *category_name(unsigned category) {
    return category == FMU_LOG_CALLS ? "logCalls" : "logStatusError";
}

static void emit(fmu_instance *inst, fmu_status status, unsigned category, const char *fmt,
                 va_list ap) {
    if (!inst->logger || !(inst->log_mask & category)) return;
    vsnprintf(inst->message, sizeof inst->message, fmt, ap);
    inst->logger(inst->environment, inst->name, status, category_name(category), inst->message);
}

fmu_status fmu_error(fmu_instance *inst, const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    emit(inst, FMU_ERROR, FMU_LOG_ERROR, fmt, ap);
    va_end(ap);
    return FMU_ERROR;
}

#if FMU_NEV > 0
/* A message in category logStatusError with status Warning (the call itself succeeds). */
static void fmu_warning(fmu_instance *inst, const char *text) {
    if (!inst->logger || !(inst->log_mask & FMU_LOG_ERROR)) return;
    inst->logger(inst->environment, inst->name, FMU_WARNING, category_name(FMU_LOG_ERROR), text);
}
#endif

void fmu_log_call(fmu_instance *inst, const char *fmt, ...) {
    va_list ap;
    if (!(inst->log_mask & FMU_LOG_CALLS)) return;
    va_start(ap, fmt);
    emit(inst, FMU_OK, FMU_LOG_CALLS, fmt, ap);
    va_end(ap);
}

int fmu_logging(const fmu_instance *inst, unsigned category) {
    return (inst->log_mask & category) != 0;
}

/* A message before an instance exists (bad instantiation arguments). */
static void early_error(fmu_logger logger, void *environment, const char *name, const char *fmt,
                        ...) {
    char text[MESSAGE_SIZE];
    va_list ap;
    if (!logger) return;
    va_start(ap, fmt);
    vsnprintf(text, sizeof text, fmt, ap);
    va_end(ap);
    logger(environment, name ? name : "", FMU_ERROR, "logStatusError", text);
}

fmu_status fmu_set_debug_logging(fmu_instance *inst, const char *function, int logging_on,
                                 size_t n, const char *const categories[]) {
    unsigned mask = 0;
    size_t i;
    if (n > 0 && !categories)
        return fmu_error(inst, "%s: categories is NULL but nCategories is %lu", function,
                         (unsigned long)n);
    if (n == 0) {
        inst->log_mask = logging_on ? FMU_LOG_ALL : 0u;
        return FMU_OK;
    }
    for (i = 0; i < n; i++) {
        if (!categories[i])
            return fmu_error(inst, "%s: category %lu is NULL", function, (unsigned long)i);
        if (strcmp(categories[i], "logStatusError") == 0)
            mask |= FMU_LOG_ERROR;
        else if (strcmp(categories[i], "logCalls") == 0)
            mask |= FMU_LOG_CALLS;
        else
            return fmu_error(inst, "%s: unknown log category \"%s\"; this FMU has "
                                   "logStatusError and logCalls", function, categories[i]);
    }
    inst->log_mask = logging_on ? (inst->log_mask | mask) : (inst->log_mask & ~mask);
    return FMU_OK;
}

/* ============================================================================ lifetime */

static void reset_values(fmu_instance *inst) {
    memset(&inst->v, 0, sizeof inst->v);
    inst->v.mode = FMU_MODE_INSTANTIATED;
    memcpy(inst->v.x, state_start, sizeof inst->v.x);
    memcpy(inst->v.u, input_start, sizeof inst->v.u);
    memcpy(inst->v.p, parameter_start, sizeof parameter_start);
    inst->v.step = FMU_DEFAULT_STEP;
    inst->dynamics_valid = inst->output_valid = inst->indicators_valid = 0;
}

fmu_instance *fmu_instantiate(const char *function, const char *instance_name,
                              fmu_interface kind, int fmi_version, const char *token,
                              fmu_logger logger, void *environment, int logging_on) {
    fmu_instance *inst;
    size_t len;
    if (!instance_name || !instance_name[0]) {
        early_error(logger, environment, instance_name,
                    "%s: instanceName must be a non-empty string", function);
        return NULL;
    }
    if (!token || strcmp(token, FMU_INSTANTIATION_TOKEN) != 0) {
        early_error(logger, environment, instance_name,
                    "%s: instantiation token \"%s\" does not match this FMU (%s, token %s): "
                    "the modelDescription.xml and the binary belong to different builds",
                    function, token ? token : "(null)", FMU_MODEL_IDENTIFIER,
                    FMU_INSTANTIATION_TOKEN);
        return NULL;
    }
    if (FMU_NEV > 0 && !FMU_EVENTS_IN_CS && kind == FMU_CO_SIMULATION) {
        early_error(logger, environment, instance_name,
                    "%s: %s has events and provides Model Exchange only", function,
                    FMU_MODEL_IDENTIFIER);
        return NULL;
    }
    if (FMU_SAMPLED && kind == FMU_MODEL_EXCHANGE) {
        early_error(logger, environment, instance_name,
                    "%s: %s is a sampled (discrete-time) system and provides Co-Simulation "
                    "only; Model Exchange is not meaningful for it",
                    function, FMU_MODEL_IDENTIFIER);
        return NULL;
    }
    inst = (fmu_instance *)calloc(1, sizeof *inst);
    len = strlen(instance_name);
    if (inst) inst->name = (char *)malloc(len + 1);
    if (!inst || !inst->name) {
        free(inst);
        early_error(logger, environment, instance_name, "%s: out of memory", function);
        return NULL;
    }
    memcpy(inst->name, instance_name, len + 1);
    inst->magic = INSTANCE_MAGIC;
    inst->kind = kind;
    inst->fmi_version = fmi_version;
    inst->logger = logger;
    inst->environment = environment;
    /* Errors are reported even with debug logging off: the importer must learn why a call
     * failed. fmiXSetDebugLogging can switch them off explicitly. */
    inst->log_mask = logging_on ? FMU_LOG_ALL : FMU_LOG_ERROR;
    reset_values(inst);
    register_instance(inst);
    return inst;
}

void fmu_free_instance(fmu_instance *inst) {
    fmu_snapshot *s, *next;
    if (!inst || !unregister_instance(inst)) return;
    for (s = inst->snapshots; s; s = next) {
        next = s->next;
        s->magic = 0;
        free(s);
    }
    inst->magic = 0;
    free(inst->name);
    free(inst);
}

void *fmu_environment(const fmu_instance *inst) { return inst->environment; }

int fmu_is_instance(const fmu_instance *inst) {
    const fmu_instance *live;
    int found = 0;
    if (!inst) return 0;
    REGISTRY_LOCK();
    for (live = live_instances; live; live = live->next_live) {
        if (live == inst) {
            found = 1;
            break;
        }
    }
    REGISTRY_UNLOCK();
    return found && inst->magic == INSTANCE_MAGIC;
}

/* ======================================================================= state machine */

unsigned fmu_mode(const fmu_instance *inst) { return inst->v.mode; }
void fmu_set_mode(fmu_instance *inst, unsigned mode) { inst->v.mode = mode; }
fmu_interface fmu_kind(const fmu_instance *inst) { return inst->kind; }
double fmu_time(const fmu_instance *inst) { return inst->v.time; }
size_t fmu_number_of_states(const fmu_instance *inst) {
    (void)inst;
    return FMU_NX;
}

const char *fmu_mode_name(const fmu_instance *inst, unsigned mode) {
    switch (mode) {
    case FMU_MODE_INSTANTIATED: return "Instantiated";
    case FMU_MODE_INITIALIZATION: return "InitializationMode";
    case FMU_MODE_EVENT: return "EventMode";
    case FMU_MODE_CONTINUOUS_TIME: return "ContinuousTimeMode";
    case FMU_MODE_STEP: return inst->fmi_version == 2 ? "StepComplete" : "StepMode";
    case FMU_MODE_TERMINATED: return "Terminated";
    case FMU_MODE_ERROR: return "Error";
    default: return "unknown mode";
    }
}

fmu_status fmu_wrong_kind(fmu_instance *inst, const char *function, fmu_interface expected) {
    return fmu_error(inst, "%s is a %s function; this instance is %s", function,
                     expected == FMU_MODEL_EXCHANGE ? "Model Exchange" : "Co-Simulation",
                     inst->kind == FMU_MODEL_EXCHANGE ? "Model Exchange" : "Co-Simulation");
}

/* "A, B, C": the names of the modes in mask, into buffer. */
static const char *mode_list(const fmu_instance *inst, unsigned mask, char *buffer,
                             size_t size) {
    unsigned bit;
    size_t used = 0;
    buffer[0] = '\0';
    for (bit = 1; bit <= FMU_MODE_ERROR; bit <<= 1) {
        if ((mask & bit) && used < size) {
            int k = snprintf(buffer + used, size - used, "%s%s", used ? ", " : "",
                             fmu_mode_name(inst, bit));
            if (k > 0) used += (size_t)k;
        }
    }
    return used ? buffer : "(no mode)";
}

int fmu_allowed(fmu_instance *inst, const char *function, unsigned allowed) {
    char list[256];
    if (inst->v.mode & allowed) return 1;
    fmu_error(inst, "%s: illegal call in %s; it is allowed only in: %s", function,
              fmu_mode_name(inst, inst->v.mode), mode_list(inst, allowed, list, sizeof list));
    return 0;
}

/* ========================================================================= evaluation */

static void invalidate(fmu_instance *inst) {
    inst->dynamics_valid = inst->output_valid = inst->indicators_valid = 0;
}

typedef int (*casadi_function)(const casadi_real **arg, casadi_real **res, casadi_int *iw,
                               casadi_real *w, int mem);

/* Evaluates a generated Function on the instance's argument and result pointers. */
static fmu_status call(fmu_instance *inst, casadi_function fn, const char *function,
                       const char *what) {
    if (fn(inst->arg, inst->res, inst->iw, inst->w, 0))
        return fmu_error(inst, "%s: evaluating %s of %s failed", function, what,
                         FMU_MODEL_IDENTIFIER);
    return FMU_OK;
}

static void clear_io(fmu_instance *inst) {
    int i;
    for (i = 0; i < FMU_SZ_ARG; i++) inst->arg[i] = NULL;
    for (i = 0; i < FMU_SZ_RES; i++) inst->res[i] = NULL;
    inst->arg[0] = &inst->v.time;
    inst->arg[1] = inst->v.x;
    inst->arg[2] = inst->v.u;
    inst->arg[3] = inst->v.p;
}

#if FMU_SAMPLED
/* One evaluation of the sample function gives both x_next and y at the current time. */
static fmu_status ensure_sample(fmu_instance *inst, const char *function) {
    if (inst->dynamics_valid && inst->output_valid) return FMU_OK;
    clear_io(inst);
    inst->res[0] = inst->dynamics;
    inst->res[1] = inst->y;
    if (call(inst, FMU_FN_DYNAMICS, function, "the sample function") != FMU_OK)
        return FMU_ERROR;
    inst->dynamics_valid = inst->output_valid = 1;
    return FMU_OK;
}
#define ensure_dynamics ensure_sample
#define ensure_output ensure_sample
#else
static fmu_status ensure_dynamics(fmu_instance *inst, const char *function) {
    if (inst->dynamics_valid) return FMU_OK;
    clear_io(inst);
    inst->res[0] = inst->dynamics;
    if (call(inst, FMU_FN_DYNAMICS, function, "the derivatives") != FMU_OK) return FMU_ERROR;
    inst->dynamics_valid = 1;
    return FMU_OK;
}

static fmu_status ensure_output(fmu_instance *inst, const char *function) {
    if (inst->output_valid) return FMU_OK;
    clear_io(inst);
    inst->res[0] = inst->y;
    if (call(inst, FMU_FN_OUTPUT, function, "the outputs") != FMU_OK) return FMU_ERROR;
    inst->output_valid = 1;
    return FMU_OK;
}
#endif

/* ============================================================================= events */

#if FMU_NEV > 0
static const int event_direction[FMU_NEV] = FMU_EVENT_DIRECTION;
static const int event_terminate[FMU_NEV] = FMU_EVENT_TERMINATE;
#if FMU_NREL > 0
static const int relation_strict[FMU_NREL] = FMU_RELATION_STRICT;
#endif

static fmu_status ensure_indicators(fmu_instance *inst, const char *function) {
    if (inst->indicators_valid) return FMU_OK;
    clear_io(inst);
    inst->res[0] = inst->g;
    if (call(inst, FMU_FN_EVENTS, function, "the event indicators") != FMU_OK) return FMU_ERROR;
    inst->indicators_valid = 1;
    return FMU_OK;
}

/* 1 when an indicator of direction dir crosses from a to b: from > 0 to <= 0 (falling) or
 * from < 0 to >= 0 (rising); the rule of toolkit/drivers/ode.c. */
static int crosses(int dir, double a, double b) {
    int falling = a > 0.0 && b <= 0.0, rising = a < 0.0 && b >= 0.0;
    return dir < 0 ? falling : dir > 0 ? rising : (falling || rising);
}

/* The indicators one explicit Euler step of delta ahead (t + delta, x + delta f) in
 * inst->g_side: the side the dynamics move each indicator to. */
static fmu_status indicators_ahead(fmu_instance *inst, const char *function, double delta) {
    double td = inst->v.time + delta;
    int i;
    if (ensure_dynamics(inst, function) != FMU_OK) return FMU_ERROR;
    for (i = 0; i < FMU_NX; i++) inst->x_scratch[i] = inst->v.x[i] + delta * inst->dynamics[i];
    clear_io(inst);
    inst->arg[0] = &td;
    inst->arg[1] = inst->x_scratch;
    inst->res[0] = inst->g_side;
    return call(inst, FMU_FN_EVENTS, function, "the event indicators");
}

static double event_delta(double t) { return 1e-9 * (fabs(t) > 1.0 ? fabs(t) : 1.0); }

/* The relations' modes from the side their switching functions are on now (a relation holds
 * where its function is positive, or zero for <=), and the indicators as the reference the
 * next crossings are judged against: the start of a run. With ahead, a switching function at
 * exactly zero takes the side the dynamics move it to (the end of a Co-Simulation step that
 * ended on the switch: the mode the solver's event gave it). */
static fmu_status start_events(fmu_instance *inst, const char *function, int ahead) {
    int k;
    if (ensure_indicators(inst, function) != FMU_OK) return FMU_ERROR;
#if FMU_NREL > 0
    if (ahead && indicators_ahead(inst, function, event_delta(inst->v.time)) != FMU_OK)
        return FMU_ERROR;
    for (k = 0; k < FMU_NREL; k++) {
        int at = FMU_NEV - FMU_NREL + k;
        double s = inst->g[at];
        if (ahead && s == 0.0 && inst->g_side[at] != 0.0)
            inst->v.p[FMU_NP + k] = inst->g_side[at] > 0.0 ? 1.0 : 0.0;
        else
            inst->v.p[FMU_NP + k] =
                (s > 0.0 || (s == 0.0 && !relation_strict[k])) ? 1.0 : 0.0;
    }
    invalidate(inst);
    if (ensure_indicators(inst, function) != FMU_OK) return FMU_ERROR;
#else
    (void)k;
    (void)ahead;
#endif
    memcpy(inst->v.g_prev, inst->g, sizeof inst->v.g_prev);
    memset(inst->v.side_ref, 0, sizeof inst->v.side_ref);
    if (!ahead) inst->v.close_events = -1; /* the start of a run: no event yet */
    return FMU_OK;
}

/* 1 when indicator i fires: it crossed in its direction since the last accepted point, and
 * is not moving back there now. An importer's integrator hands back states that carry its
 * error: a root it reports just after a bounce with h = -1e-19 while the ball rises, or, near
 * the end of a bouncing ball's flights, values that wobble around zero at its tolerance; a
 * crossing counts only where the indicator is not moving back to the side it came from
 * (inst->g_side: one Euler step ahead, computed once per call in *ahead). */
static fmu_status fires(fmu_instance *inst, const char *function, int i, int *ahead,
                        int *result) {
    double ref = inst->v.g_prev[i];
    *result = crosses(event_direction[i], ref, inst->g[i]);
    if (!*result) return FMU_OK;
    if (!*ahead) {
        if (indicators_ahead(inst, function, event_delta(inst->v.time)) != FMU_OK)
            return FMU_ERROR;
        *ahead = 1;
        if (ensure_indicators(inst, function) != FMU_OK) return FMU_ERROR;
    }
    if ((ref > 0.0 && inst->g_side[i] > inst->g[i]) || (ref < 0.0 && inst->g_side[i] < inst->g[i]))
        *result = 0;
    return FMU_OK;
}

/* The reference of indicator i from its value now, unless it crossed but is moving back (a
 * crossing that did not fire: it keeps the side it came from, so that it fires when it does
 * go on) or is still short of the side it left zero to at its last event. */
static void accept_value(fmu_instance *inst, int i) {
    double *ref = &inst->v.g_prev[i];
    if (crosses(event_direction[i], *ref, inst->g[i])) return;
    if (inst->v.side_ref[i] != 0.0 && !(inst->g[i] * *ref > 0.0)) return;
    *ref = inst->g[i];
    inst->v.side_ref[i] = 0.0;
}

static void accept_point(fmu_instance *inst) {
    int i;
    for (i = 0; i < FMU_NEV; i++) accept_value(inst, i);
}

/* The end of an accepted integrator step: an indicator that crossed asks for Event Mode (and
 * the last accepted point stays the reference, so the event finds the crossing); else this
 * point becomes the reference. */
fmu_status fmu_completed_step(fmu_instance *inst, const char *function, int *enter_event) {
    int i, ahead = 0, f;
    *enter_event = 0;
    if (ensure_indicators(inst, function) != FMU_OK) return FMU_ERROR;
    for (i = 0; i < FMU_NEV && !*enter_event; i++) {
        if (fires(inst, function, i, &ahead, &f) != FMU_OK) return FMU_ERROR;
        *enter_event = f;
    }
    if (!*enter_event) accept_point(inst);
    return FMU_OK;
}

/* The events at the current time: every indicator that crossed since the last accepted point
 * fires; the reset gives the states after the events from those before; what the reset itself
 * makes cross fires too (event iteration, EVENT_ITERATIONS at most). An indicator that fired
 * is judged next from the side the dynamics after the event move it to (one explicit Euler
 * step of 1e-9 s, relative to t): the rule of toolkit/drivers/ode.c, so a ball that bounced
 * at h = 0 falls again onto a crossing. A relation that fired takes the mode of that side. */
fmu_status fmu_handle_events(fmu_instance *inst, const char *function, int *values_changed,
                             int *terminate) {
    int i, it, any = 0, count = 0;
    double t = inst->v.time, delta = event_delta(t);
    *values_changed = *terminate = 0;
    int ahead = 0, f;
    if (ensure_indicators(inst, function) != FMU_OK) return FMU_ERROR;
    for (i = 0; i < FMU_NEV; i++) {
        inst->was_above[i] = 0.0;
        if (fires(inst, function, i, &ahead, &f) != FMU_OK) return FMU_ERROR;
        inst->fired[i] = f ? 1.0 : 0.0;
        any |= f;
    }
    memcpy(inst->g_before, inst->v.g_prev, sizeof inst->g_before);
    for (it = 0; any; it++) {
        if (it >= EVENT_ITERATIONS)
            return fmu_error(inst, "%s: the events at t = %.17g s did not settle in %d "
                                   "iterations (events that keep firing each other: "
                                   "chattering)", function, t, EVENT_ITERATIONS);
        clear_io(inst);
        inst->arg[4] = inst->fired;
        inst->res[0] = inst->x_after;
        if (call(inst, FMU_FN_RESET, function, "the event reset") != FMU_OK) return FMU_ERROR;
        for (i = 0; i < FMU_NEV; i++) {
            if (inst->fired[i] == 0.0) continue;
            if (inst->was_above[i] == 0.0)
                inst->was_above[i] = inst->g_before[i] > 0.0 ? 1.0 : -1.0;
            *terminate |= event_terminate[i];
            count++;
        }
        for (i = 0; i < FMU_NX; i++) {
            if (!isfinite(inst->x_after[i]))
                return fmu_error(inst, "%s: the event at t = %.17g s sets state %s to %g",
                                 function, t, variable_names[1 + i], inst->x_after[i]);
            if (inst->x_after[i] != inst->v.x[i]) *values_changed = 1;
        }
        if (FMU_NX > 0) memcpy(inst->v.x, inst->x_after, sizeof inst->v.x);
        memcpy(inst->g_before, inst->g, sizeof inst->g_before);
        invalidate(inst);
        if (ensure_indicators(inst, function) != FMU_OK) return FMU_ERROR;
        any = 0;
        for (i = 0; i < FMU_NEV; i++) {
            inst->fired[i] =
                crosses(event_direction[i], inst->g_before[i], inst->g[i]) ? 1.0 : 0.0;
            any |= inst->fired[i] != 0.0;
        }
    }
    if (count == 0) { /* nothing fired (a crossing against its direction): a new reference */
        accept_point(inst);
        return FMU_OK;
    }
    if (inst->v.close_events >= 0 && t - inst->v.last_event_time < ZENO_INTERVAL)
        inst->v.close_events += 1;
    else
        inst->v.close_events = 0;
    inst->v.last_event_time = t;
    if (inst->v.close_events >= ZENO_COUNT) {
        char text[200];
        snprintf(text, sizeof text, "%s: events accumulate at t = %.17g s (a Zeno point: %d "
                 "successive instants closer than %g s); the simulation ends there", function,
                 t, ZENO_COUNT, ZENO_INTERVAL);
        fmu_warning(inst, text);
        *terminate = 1;
    }
    /* the side each fired indicator leaves zero to */
    if (indicators_ahead(inst, function, delta) != FMU_OK) return FMU_ERROR;
    for (i = 0; i < FMU_NEV; i++) {
        double *g0 = &inst->v.g_prev[i];
        if (inst->was_above[i] == 0.0) { /* not fired: its value (or the side it keeps) */
            accept_value(inst, i);
            continue;
        }
        inst->v.side_ref[i] = 1.0;
        if (inst->g_side[i] != inst->g[i])
            *g0 = inst->g_side[i] > inst->g[i] ? 1e-300 : -1e-300;
        else
            *g0 = inst->was_above[i] > 0.0 ? -1e-300 : 1e-300;
        if (i >= FMU_NEV - FMU_NREL)
            inst->v.p[FMU_NP + (i - (FMU_NEV - FMU_NREL))] = *g0 > 0.0 ? 1.0 : 0.0;
    }
    invalidate(inst);
    return FMU_OK;
}
#else
fmu_status fmu_completed_step(fmu_instance *inst, const char *function, int *enter_event) {
    (void)inst;
    (void)function;
    *enter_event = 0;
    return FMU_OK;
}

fmu_status fmu_handle_events(fmu_instance *inst, const char *function, int *values_changed,
                             int *terminate) {
    (void)inst;
    (void)function;
    *values_changed = *terminate = 0;
    return FMU_OK;
}
#endif

int fmu_number_of_event_indicators(void) { return FMU_NEV; }

/* ================================================================== value references */

static int role_of(unsigned vr, fmu_role *role, int *index) {
    static const struct { fmu_role role; long first; } ranges[] = {
        {FMU_ROLE_TIME, FMU_VR_FIRST_TIME},
        {FMU_ROLE_STATE, FMU_NX > 0 ? FMU_VR_FIRST_TIME + 1 : -1},
#if !FMU_SAMPLED
        {FMU_ROLE_DERIVATIVE, FMU_VR_FIRST_TIME + 1 + FMU_NX},
#endif
        {FMU_ROLE_INPUT, FMU_VR_FIRST_TIME + 1 + (FMU_SAMPLED ? 1 : 2) * FMU_NX},
        {FMU_ROLE_OUTPUT, FMU_VR_FIRST_TIME + 1 + (FMU_SAMPLED ? 1 : 2) * FMU_NX + FMU_NU},
        {FMU_ROLE_PARAMETER,
         FMU_VR_FIRST_TIME + 1 + (FMU_SAMPLED ? 1 : 2) * FMU_NX + FMU_NU + FMU_NY},
        {FMU_SAMPLED ? FMU_ROLE_SAMPLE_TIME : FMU_ROLE_FIXED_STEP,
         FMU_VR_FIRST_TIME + 1 + (FMU_SAMPLED ? 1 : 2) * FMU_NX + FMU_NU + FMU_NY + FMU_NP},
        {FMU_ROLE_EVENT_INDICATOR,
         FMU_VR_FIRST_TIME + 2 + (FMU_SAMPLED ? 1 : 2) * FMU_NX + FMU_NU + FMU_NY + FMU_NP},
    };
    static const long sizes[] = {1,      FMU_NX,
#if !FMU_SAMPLED
                                 FMU_NX,
#endif
                                 FMU_NU, FMU_NY, FMU_NP, 1, FMU_NEV};
    size_t k;
    if (vr >= FMU_NVR) return 0;
    for (k = 0; k < sizeof sizes / sizeof sizes[0]; k++) {
        long first = ranges[k].first;
        if (sizes[k] > 0 && (long)vr >= first && (long)vr < first + sizes[k]) {
            *role = ranges[k].role;
            *index = (int)((long)vr - first);
            return 1;
        }
    }
    return 0;
}

static fmu_status unknown_vr(fmu_instance *inst, const char *function, unsigned vr) {
    return fmu_error(inst, "%s: unknown value reference %u (this FMU's value references are "
                           "0..%d)", function, vr, FMU_NVR - 1);
}

static fmu_status check_arrays(fmu_instance *inst, const char *function, const void *vr,
                               size_t nvr, const void *values, size_t nvalues) {
    if (nvr > 0 && !vr)
        return fmu_error(inst, "%s: valueReferences is NULL but nValueReferences is %lu",
                         function, (unsigned long)nvr);
    if (nvalues > 0 && !values)
        return fmu_error(inst, "%s: values is NULL but %lu values are expected", function,
                         (unsigned long)nvalues);
    if (nvalues != nvr)
        return fmu_error(inst, "%s: nValues is %lu but nValueReferences is %lu; every "
                               "variable of this FMU is a scalar", function,
                         (unsigned long)nvalues, (unsigned long)nvr);
    return FMU_OK;
}

fmu_status fmu_get_float64(fmu_instance *inst, const char *function, const unsigned vr[],
                           size_t nvr, double values[], size_t nvalues) {
    size_t i;
    fmu_role role;
    int index;
    if (check_arrays(inst, function, vr, nvr, values, nvalues) != FMU_OK) return FMU_ERROR;
    for (i = 0; i < nvr; i++)
        if (!role_of(vr[i], &role, &index)) return unknown_vr(inst, function, vr[i]);
    for (i = 0; i < nvr; i++) {
        role_of(vr[i], &role, &index);
        switch (role) {
        case FMU_ROLE_TIME: values[i] = inst->v.time; break;
        case FMU_ROLE_STATE: values[i] = inst->v.x[index]; break;
        case FMU_ROLE_DERIVATIVE:
            if (ensure_dynamics(inst, function) != FMU_OK) return FMU_ERROR;
            values[i] = inst->dynamics[index];
            break;
        case FMU_ROLE_INPUT: values[i] = inst->v.u[index]; break;
        case FMU_ROLE_OUTPUT:
            if (ensure_output(inst, function) != FMU_OK) return FMU_ERROR;
            values[i] = inst->y[index];
            break;
        case FMU_ROLE_PARAMETER: values[i] = inst->v.p[index]; break;
        case FMU_ROLE_FIXED_STEP:
        case FMU_ROLE_SAMPLE_TIME: values[i] = inst->v.step; break;
        case FMU_ROLE_EVENT_INDICATOR:
#if FMU_NEV > 0
            if (ensure_indicators(inst, function) != FMU_OK) return FMU_ERROR;
            values[i] = inst->g[index];
#endif
            break;
        }
    }
    return FMU_OK;
}

/* Modes in which a variable of this role may be set.
 *
 * Model Exchange also accepts states and tunable parameters in Event and Continuous-Time Mode:
 * the FMU has no events, so any time is a consistent point to change them, and importers that
 * evaluate an FMU as a function f(t, x, u, p) (CasADi's DaeBuilder) set them with SetReal /
 * SetFloat64 there. A state set this way is the same as fmiXSetContinuousStates on it. */
static unsigned settable_modes(const fmu_instance *inst, fmu_role role) {
    const unsigned before = FMU_MODE_INSTANTIATED | FMU_MODE_INITIALIZATION;
    const unsigned me_running = inst->kind == FMU_MODEL_EXCHANGE
                                    ? FMU_MODE_EVENT | FMU_MODE_CONTINUOUS_TIME
                                    : 0u;
    switch (role) {
    case FMU_ROLE_FIXED_STEP: return before;
    case FMU_ROLE_STATE: return before | me_running;
    case FMU_ROLE_INPUT: return before | me_running | FMU_MODE_STEP;
    case FMU_ROLE_PARAMETER: return before | me_running | FMU_MODE_STEP;
    default: return 0;
    }
}

static void bounds_of(fmu_role role, int index, double *lo, double *hi) {
    *lo = -INFINITY;
    *hi = INFINITY;
    if (role == FMU_ROLE_STATE) {
        *lo = state_min[index];
        *hi = state_max[index];
    } else if (role == FMU_ROLE_INPUT) {
        *lo = input_min[index];
        *hi = input_max[index];
    } else if (role == FMU_ROLE_PARAMETER) {
        *lo = parameter_min[index];
        *hi = parameter_max[index];
    }
}

fmu_status fmu_set_float64(fmu_instance *inst, const char *function, const unsigned vr[],
                           size_t nvr, const double values[], size_t nvalues) {
    size_t i;
    fmu_role role;
    int index;
    double lo, hi;
    if (check_arrays(inst, function, vr, nvr, values, nvalues) != FMU_OK) return FMU_ERROR;
    /* Check everything first: a refused call changes nothing. */
    for (i = 0; i < nvr; i++) {
        if (!role_of(vr[i], &role, &index)) return unknown_vr(inst, function, vr[i]);
        if (!settable_modes(inst, role))
            return fmu_error(inst, "%s: %s (value reference %u) is %s and cannot be set",
                             function, variable_names[vr[i]], vr[i], role_phrases[role]);
        if (!(settable_modes(inst, role) & inst->v.mode)) {
            char list[256];
            return fmu_error(inst, "%s: %s (value reference %u) cannot be set in %s; it can be "
                                   "set in: %s", function, variable_names[vr[i]], vr[i],
                             fmu_mode_name(inst, inst->v.mode),
                             mode_list(inst, settable_modes(inst, role), list, sizeof list));
        }
        bounds_of(role, index, &lo, &hi);
        if (!isfinite(values[i]) || values[i] < lo || values[i] > hi)
            return fmu_error(inst, "%s: value %g for %s (value reference %u) is not a finite "
                                   "number within its bounds [%g, %g]", function, values[i],
                             variable_names[vr[i]], vr[i], lo, hi);
        if (role == FMU_ROLE_FIXED_STEP && !(values[i] > 0))
            return fmu_error(inst, "%s: fixed_step must be > 0 s, got %g", function, values[i]);
    }
    for (i = 0; i < nvr; i++) {
        role_of(vr[i], &role, &index);
        switch (role) {
        case FMU_ROLE_STATE: inst->v.x[index] = values[i]; break;
        case FMU_ROLE_INPUT: inst->v.u[index] = values[i]; break;
        case FMU_ROLE_PARAMETER: inst->v.p[index] = values[i]; break;
        case FMU_ROLE_FIXED_STEP: inst->v.step = values[i]; break;
        default: break;
        }
    }
    if (nvr > 0) invalidate(inst);
    return FMU_OK;
}

fmu_status fmu_no_variables_of_type(fmu_instance *inst, const char *function,
                                    const unsigned vr[], size_t nvr, const char *type_name) {
    if (nvr == 0) return FMU_OK;
    if (!vr)
        return fmu_error(inst, "%s: valueReferences is NULL but nValueReferences is %lu",
                         function, (unsigned long)nvr);
    if (vr[0] < FMU_NVR)
        return fmu_error(inst, "%s: %s (value reference %u) is not of type %s: every variable "
                               "of this FMU is a Float64 (Real)", function,
                         variable_names[vr[0]], vr[0], type_name);
    return unknown_vr(inst, function, vr[0]);
}

/* ===================================================================== initialization */

fmu_status fmu_setup_experiment(fmu_instance *inst, double start_time, int stop_time_defined,
                                double stop_time) {
    if (!isfinite(start_time))
        return fmu_error(inst, "startTime must be finite, got %g", start_time);
    if (stop_time_defined && !(stop_time >= start_time))
        return fmu_error(inst, "stopTime %g is before startTime %g", stop_time, start_time);
    inst->v.time = inst->v.start_time = start_time;
    inst->v.stop_time_defined = stop_time_defined != 0;
    inst->v.stop_time = stop_time_defined ? stop_time : INFINITY;
    invalidate(inst);
    return FMU_OK;
}

fmu_status fmu_enter_initialization(fmu_instance *inst) {
    inst->v.mode = FMU_MODE_INITIALIZATION;
    return FMU_OK;
}

fmu_status fmu_exit_initialization(fmu_instance *inst) {
#if FMU_NEV > 0
    if (start_events(inst, "fmiExitInitializationMode", 0) != FMU_OK) return FMU_ERROR;
#endif
    inst->v.mode = inst->kind == FMU_MODEL_EXCHANGE ? FMU_MODE_EVENT : FMU_MODE_STEP;
    return FMU_OK;
}

fmu_status fmu_terminate(fmu_instance *inst) {
    inst->v.mode = FMU_MODE_TERMINATED;
    return FMU_OK;
}

fmu_status fmu_reset(fmu_instance *inst) {
    reset_values(inst);
    return FMU_OK;
}

/* ===================================================================== Model Exchange */

static fmu_status check_state_array(fmu_instance *inst, const char *function, const void *x,
                                    size_t nx, const char *what) {
    if (nx != FMU_NX)
        return fmu_error(inst, "%s: %s has %lu elements but this FMU has %d continuous states",
                         function, what, (unsigned long)nx, FMU_NX);
    if (nx > 0 && !x) return fmu_error(inst, "%s: %s is NULL", function, what);
    return FMU_OK;
}

fmu_status fmu_set_time(fmu_instance *inst, double time) {
    if (!isfinite(time)) return fmu_error(inst, "time must be finite, got %g", time);
    inst->v.time = time;
    invalidate(inst);
    return FMU_OK;
}

fmu_status fmu_set_states(fmu_instance *inst, const char *function, const double x[],
                          size_t nx) {
    size_t i;
    if (check_state_array(inst, function, x, nx, "x") != FMU_OK) return FMU_ERROR;
    for (i = 0; i < nx; i++)
        if (!isfinite(x[i]))
            return fmu_error(inst, "%s: state %s = %g is not finite", function,
                             variable_names[1 + i], x[i]);
    if (nx > 0) memcpy(inst->v.x, x, nx * sizeof x[0]);
    invalidate(inst);
    return FMU_OK;
}

fmu_status fmu_get_states(fmu_instance *inst, const char *function, double x[], size_t nx) {
    if (check_state_array(inst, function, x, nx, "x") != FMU_OK) return FMU_ERROR;
    if (nx > 0) memcpy(x, inst->v.x, nx * sizeof x[0]);
    return FMU_OK;
}

fmu_status fmu_get_derivatives(fmu_instance *inst, const char *function, double xdot[],
                               size_t nx) {
    if (check_state_array(inst, function, xdot, nx, "derivatives") != FMU_OK) return FMU_ERROR;
    if (FMU_SAMPLED)
        return fmu_error(inst, "%s: a sampled system has no continuous-time derivatives",
                         function);
    if (ensure_dynamics(inst, function) != FMU_OK) return FMU_ERROR;
    if (nx > 0) memcpy(xdot, inst->dynamics, nx * sizeof xdot[0]);
    return FMU_OK;
}

fmu_status fmu_get_nominals(fmu_instance *inst, const char *function, double nominals[],
                            size_t nx) {
    size_t i;
    if (check_state_array(inst, function, nominals, nx, "nominals") != FMU_OK) return FMU_ERROR;
    for (i = 0; i < nx; i++) nominals[i] = 1.0;
    return FMU_OK;
}

fmu_status fmu_get_event_indicators(fmu_instance *inst, const char *function,
                                    double indicators[], size_t n) {
    if (n != FMU_NEV) {
        if (FMU_NEV == 0)
            return fmu_error(inst, "%s: asked for %lu event indicators but this FMU has none",
                             function, (unsigned long)n);
        return fmu_error(inst, "%s: asked for %lu event indicators but this FMU has %d",
                         function, (unsigned long)n, FMU_NEV);
    }
#if FMU_NEV > 0
    if (!indicators) return fmu_error(inst, "%s: eventIndicators is NULL", function);
    if (ensure_indicators(inst, function) != FMU_OK) return FMU_ERROR;
    memcpy(indicators, inst->g, FMU_NEV * sizeof indicators[0]);
#else
    (void)indicators;
#endif
    return FMU_OK;
}

/* ====================================================================== Co-Simulation */

/* A failed step: back to the state and time of the start of the communication step, and into
 * the Error mode (FMI 2.0 sec. 4.2.3, FMI 3.0 sec. 4.3.4: after fmiXError only getters, the FMU
 * state functions, Reset and FreeInstance are allowed). Returns FMU_ERROR. */
static fmu_status fail_step(fmu_instance *inst, double t) {
    memcpy(inst->v.x, inst->x_step_start, sizeof inst->v.x);
    inst->v.time = t;
    invalidate(inst);
    inst->v.mode = FMU_MODE_ERROR;
    return FMU_ERROR;
}

static fmu_status non_finite_state(fmu_instance *inst, const char *function, double t) {
    int i;
    for (i = 0; i < FMU_NX; i++) {
        if (!isfinite(inst->x_scratch[i])) {
            fmu_error(inst, "%s: state %s became %g in the step from t = %.17g s; the "
                            "state is left at the start of the communication step. "
#if FMU_SAMPLED
                            "Check the inputs and parameters",
#else
                            "Reduce fixed_step or check the inputs and parameters",
#endif
                      function, variable_names[1 + i], inst->x_scratch[i], t);
            return fail_step(inst, t);
        }
    }
    return FMU_OK;
}

int fmu_terminated(const fmu_instance *inst) { return inst->v.terminated; }

#if FMU_EVENTS_IN_CS
/* The loop driver's statuses (toolkit/drivers/common.c and ode.c). */
#define SOLVER_OK 0
#define SOLVER_TERMINATED 7
#define SOLVER_ZENO 8
#define SOLVER_STEPS 1000000L
#define SOLVER_EVENTS 1000000L
/* Events closer than this [s] five times in a row are a Zeno point (SolverSettings' default). */
#define SOLVER_MIN_EVENT_INTERVAL 1e-9

extern int FMU_FN_SOLVER(int method, int u_rows, const double *x0, const double *p,
                         const double *u, long n_out, const double *t_out, double rtol,
                         double atol, double h_init, double hmax, long max_steps,
                         const int *dir, const int *terminate, double min_interval,
                         long max_events, long capacity, double *rec_t, long *rec_i,
                         double *rec_x, double *x_out, double *stats, long *bad);

static const char *solver_failure(int status) {
    switch (status) {
    case 1: return "a state became NaN or Inf";
    case 2: return "a generated function reported an error";
    case 3: return "the solver used its step budget (the model is stiff: export with "
                   "--solver rodas4)";
    case 4: return "the step size fell below the round-off of the time";
    case 5: return "the stiff solver's iteration matrix stayed singular";
    case 9: return "the event iteration did not settle at one instant (chattering)";
    case 10: return "too many events";
    case -1: return "out of memory";
    default: return "the solver failed";
    }
}

/* One run of the solver from (t0, x) to t1 with the inputs and modes held; x_out gets the
 * state at t1 (row 1). Returns the driver's status; stats[6] is the time reached. */
static int solve(fmu_instance *inst, double t0, double t1, const int *terminate,
                 double *x_out, double *stats) {
    double t_out[2], rec_t = 0.0, rec_x = 0.0;
    long rec_i = 0, bad = -1;
    t_out[0] = t0;
    t_out[1] = t1;
    return FMU_FN_SOLVER(FMU_SOLVER_METHOD, 0, inst->v.x, inst->v.p, inst->v.u, 2, t_out,
                         FMU_SOLVER_RTOL, FMU_SOLVER_ATOL, 0.0, 1e300, SOLVER_STEPS,
                         event_direction, terminate, SOLVER_MIN_EVENT_INTERVAL, SOLVER_EVENTS,
                         0, &rec_t, &rec_i, &rec_x, x_out, stats, &bad);
}

/* doStep of a model with events: the solver integrates from t to t + h, locating and handling
 * the events on the way as in a toolkit run; at the end the relations' modes are taken afresh
 * from their switching functions (each step is a run of its own). An event with terminate
 * ends the step at its instant: the state there (after the events), *terminated set. */
static fmu_status do_step_with_events(fmu_instance *inst, const char *function,
                                      double current_time, double step_size,
                                      int *terminated) {
    static const int no_terminate[FMU_NEV] = {0};
    double x_out[2 * ALLOC(FMU_NX)], stats[10], t_end = current_time + step_size;
    int status, i;
    memcpy(inst->x_step_start, inst->v.x, sizeof inst->v.x);
    status = solve(inst, current_time, t_end, event_terminate, x_out, stats);
    if (status == SOLVER_TERMINATED || status == SOLVER_ZENO) {
        double t_stop = stats[6];
        if (status == SOLVER_ZENO)
            fmu_error(inst, "%s: events accumulate at t = %.17g s (a Zeno point); the "
                            "simulation ends there", function, t_stop);
        /* again to the instant, without ending there, for the state after its events */
        status = t_stop > current_time
                     ? solve(inst, current_time, t_stop, no_terminate, x_out, stats)
                     : SOLVER_OK;
        if (t_stop <= current_time)
            for (i = 0; i < FMU_NX; i++) x_out[FMU_NX + i] = inst->v.x[i];
        if (status != SOLVER_OK && status != SOLVER_ZENO) {
            fmu_error(inst, "%s: from t = %.17g s: %s", function, current_time,
                      solver_failure(status));
            return fail_step(inst, current_time);
        }
        t_end = t_stop;
        *terminated = 1;
    } else if (status != SOLVER_OK) {
        fmu_error(inst, "%s: the step from t = %.17g s stopped at t = %.17g s: %s; the state "
                        "is left at the start of the communication step", function,
                  current_time, stats[6], solver_failure(status));
        return fail_step(inst, current_time);
    }
    if (FMU_NX > 0) memcpy(inst->v.x, x_out + FMU_NX, sizeof inst->v.x);
    inst->v.time = t_end;
    invalidate(inst);
    if (start_events(inst, function, 1) != FMU_OK) return fail_step(inst, current_time);
    return FMU_OK;
}
#endif

fmu_status fmu_do_step(fmu_instance *inst, const char *function, double current_time,
                       double step_size) {
    double t0 = inst->v.time, count, dt;
    long n, i;
    if (inst->v.terminated)
        return fmu_error(inst, "%s: the simulation was ended by an event of the model at "
                               "t = %.17g s; call fmiXTerminate", function, t0);
    if (!(isfinite(step_size) && step_size > 0))
        return fmu_error(inst, "%s: communicationStepSize must be > 0 and finite, got %g",
                         function, step_size);
    if (!isfinite(current_time) ||
        fabs(current_time - t0) > TIME_TOLERANCE * fmax(1.0, fabs(t0)))
        return fmu_error(inst, "%s: currentCommunicationPoint %.17g s is not the FMU's time "
                               "%.17g s", function, current_time, t0);
    if (current_time + step_size >
        inst->v.stop_time + TIME_TOLERANCE * fmax(1.0, fabs(inst->v.stop_time)))
        return fmu_error(inst, "%s: the step to %.17g s passes stopTime %.17g s", function,
                         current_time + step_size, inst->v.stop_time);
#if FMU_EVENTS_IN_CS
    {
        int terminated = 0;
        (void)count, (void)dt, (void)n, (void)i;
        if (do_step_with_events(inst, function, current_time, step_size, &terminated) !=
            FMU_OK)
            return FMU_ERROR;
        if (terminated) {
            inst->v.terminated = 1;
            return FMU_DISCARD;
        }
        return FMU_OK;
    }
#endif
#if FMU_SAMPLED
    count = floor(step_size / inst->v.step + 0.5);
    if (count < 1 || fabs(step_size - count * inst->v.step) >
                         TIME_TOLERANCE * fmax(step_size, inst->v.step))
        return fmu_error(inst, "%s: communicationStepSize %.17g s is not a whole number of "
                               "samples of %.17g s", function, step_size, inst->v.step);
#else
    /* ceil(H/h) equal steps; a step size within 1e-9 relative of a multiple of h does not add
     * a step (communication points computed as start + k*H carry round-off). */
    count = ceil(step_size / inst->v.step * (1.0 - TIME_TOLERANCE));
    if (count < 1) count = 1;
#endif
    if (count > MAX_SUBSTEPS)
        return fmu_error(inst, "%s: communicationStepSize %g s would take %.0f steps of %g s",
                         function, step_size, count, inst->v.step);
    n = (long)count;
    dt = step_size / (double)n;
    memcpy(inst->x_step_start, inst->v.x, sizeof inst->v.x);
    for (i = 0; i < n; i++) {
        double ti = current_time + (double)i * dt;
#if FMU_SAMPLED
        if (inst->v.time != ti) {
            inst->v.time = ti;
            invalidate(inst);
        }
        if (ensure_sample(inst, function) != FMU_OK) return fail_step(inst, current_time);
        memcpy(inst->x_scratch, inst->dynamics, sizeof inst->x_scratch);
#else
        inst->v.time = ti;
        clear_io(inst);
        inst->arg[4] = &dt;
        inst->res[0] = inst->x_scratch;
        if (call(inst, FMU_FN_RK4, function, "the RK4 step") != FMU_OK)
            return fail_step(inst, current_time);
#endif
        if (non_finite_state(inst, function, current_time) != FMU_OK) return FMU_ERROR;
        memcpy(inst->v.x, inst->x_scratch, sizeof inst->v.x);
        invalidate(inst);
    }
    inst->v.time = current_time + step_size;
    invalidate(inst);
    return FMU_OK;
}

/* ========================================================================== FMU state */

static fmu_snapshot **find_snapshot(fmu_instance *inst, const void *state) {
    fmu_snapshot **link;
    for (link = &inst->snapshots; *link; link = &(*link)->next)
        if ((const void *)*link == state) return link;
    return NULL;
}

static fmu_status foreign_state(fmu_instance *inst, const char *function) {
    return fmu_error(inst, "%s: the FMU state pointer was not created by this instance (or was "
                           "freed); use a state from fmiXGetFMUState / DeserializeFMUState of "
                           "this instance", function);
}

fmu_status fmu_get_fmu_state(fmu_instance *inst, const char *function, void **state) {
    fmu_snapshot *s;
    if (!state) return fmu_error(inst, "%s: FMUState is NULL", function);
    if (*state) {
        fmu_snapshot **link = find_snapshot(inst, *state);
        if (!link) return foreign_state(inst, function);
        s = *link;
    } else {
        s = (fmu_snapshot *)calloc(1, sizeof *s);
        if (!s) return fmu_error(inst, "%s: out of memory", function);
        s->magic = SNAPSHOT_MAGIC;
        s->next = inst->snapshots;
        inst->snapshots = s;
    }
    s->kind = inst->kind;
    s->values = inst->v;
    *state = s;
    return FMU_OK;
}

fmu_status fmu_set_fmu_state(fmu_instance *inst, const char *function, void *state) {
    fmu_snapshot **link;
    if (!state) return fmu_error(inst, "%s: FMUState is NULL", function);
    link = find_snapshot(inst, state);
    if (!link) return foreign_state(inst, function);
    inst->v = (*link)->values;
    invalidate(inst);
    return FMU_OK;
}

fmu_status fmu_free_fmu_state(fmu_instance *inst, const char *function, void **state) {
    fmu_snapshot **link, *s;
    if (!state) return fmu_error(inst, "%s: FMUState is NULL", function);
    if (!*state) return FMU_OK; /* freeing nothing is allowed */
    link = find_snapshot(inst, *state);
    if (!link) return foreign_state(inst, function);
    s = *link;
    *link = s->next;
    s->magic = 0;
    free(s);
    *state = NULL;
    return FMU_OK;
}

/* Serialized layout (native byte order; for the same FMU on the same platform):
 *   char[8] "TKFMUST", char[48] instantiation token (NUL padded),
 *   uint32 format, interface, mode, stopTimeDefined, nx, nu, np,
 *   double time, startTime, stopTime, step, x[nx], u[nu], p[np],
 *   and with events: the relations' modes[nrel], the indicators' references g_prev[nev] and
 *   whether each is a side (side_ref[nev], 0 or 1). */
#define SERIAL_WORDS 7
#define SERIAL_EVENT_DOUBLES (FMU_NEV > 0 ? FMU_NREL + 2 * FMU_NEV : 0)
#define SERIAL_SIZE                                                                          \
    (8 + TOKEN_FIELD + SERIAL_WORDS * 4 +                                                    \
     (4 + FMU_NX + FMU_NU + FMU_NP + SERIAL_EVENT_DOUBLES) * sizeof(double))

fmu_status fmu_serialized_size(fmu_instance *inst, const char *function, void *state,
                               size_t *size) {
    if (!size) return fmu_error(inst, "%s: size is NULL", function);
    if (!state || !find_snapshot(inst, state)) return foreign_state(inst, function);
    *size = SERIAL_SIZE;
    return FMU_OK;
}

static unsigned char *put(unsigned char *at, const void *data, size_t n) {
    memcpy(at, data, n);
    return at + n;
}

fmu_status fmu_serialize(fmu_instance *inst, const char *function, void *state,
                         unsigned char bytes[], size_t size) {
    fmu_snapshot **link;
    const fmu_values *v;
    char token[TOKEN_FIELD];
    unsigned words[SERIAL_WORDS];
    double times[4];
    unsigned char *at = bytes;
    if (!state || !(link = find_snapshot(inst, state))) return foreign_state(inst, function);
    if (!bytes) return fmu_error(inst, "%s: serializedState is NULL", function);
    if (size < SERIAL_SIZE)
        return fmu_error(inst, "%s: buffer of %lu bytes is smaller than the %lu bytes of a "
                               "serialized state", function, (unsigned long)size,
                         (unsigned long)SERIAL_SIZE);
    v = &(*link)->values;
    memset(token, 0, sizeof token);
    strncpy(token, FMU_INSTANTIATION_TOKEN, sizeof token - 1);
    words[0] = SERIAL_FORMAT;
    words[1] = (unsigned)(*link)->kind;
    words[2] = v->mode;
    words[3] = (unsigned)v->stop_time_defined;
    words[4] = FMU_NX;
    words[5] = FMU_NU;
    words[6] = FMU_NP;
    times[0] = v->time;
    times[1] = v->start_time;
    times[2] = v->stop_time;
    times[3] = v->step;
    at = put(at, SERIAL_MAGIC, 8);
    at = put(at, token, TOKEN_FIELD);
    at = put(at, words, sizeof words);
    at = put(at, times, sizeof times);
    at = put(at, v->x, FMU_NX * sizeof(double));
    at = put(at, v->u, FMU_NU * sizeof(double));
    at = put(at, v->p, FMU_NP * sizeof(double));
    if (FMU_NEV > 0) {
        at = put(at, v->p + FMU_NP, FMU_NREL * sizeof(double));
        at = put(at, v->g_prev, FMU_NEV * sizeof(double));
        put(at, v->side_ref, FMU_NEV * sizeof(double));
    }
    return FMU_OK;
}

/* The doubles of a deserialized state obey the rules of the setters (finite, within bounds, a
 * step > 0): bytes from elsewhere must not restore values no call could have set. */
static fmu_status check_restored(fmu_instance *inst, const char *function, const double *values,
                                 int n, const double *lo, const double *hi, long first_vr) {
    int i;
    for (i = 0; i < n; i++)
        if (!isfinite(values[i]) || values[i] < lo[i] || values[i] > hi[i])
            return fmu_error(inst, "%s: the serialized state holds %s = %g, not a finite value "
                                   "within its bounds [%g, %g]", function,
                             variable_names[first_vr + i], values[i], lo[i], hi[i]);
    return FMU_OK;
}

static fmu_status check_restored_values(fmu_instance *inst, const char *function,
                                        const fmu_values *v) {
    const long first_input = FMU_VR_FIRST_TIME + 1 + (FMU_SAMPLED ? 1 : 2) * FMU_NX;
    if (!isfinite(v->time) || !isfinite(v->start_time) || isnan(v->stop_time) ||
        v->stop_time < v->start_time)
        return fmu_error(inst, "%s: the serialized state holds time %g, startTime %g, stopTime "
                               "%g: not finite times in order", function, v->time,
                         v->start_time, v->stop_time);
    if (!(isfinite(v->step) && v->step > 0))
        return fmu_error(inst, "%s: the serialized state holds the step %g s; it must be a "
                               "finite number > 0", function, v->step);
    if (check_restored(inst, function, v->x, FMU_NX, state_min, state_max,
                       FMU_VR_FIRST_TIME + 1) != FMU_OK ||
        check_restored(inst, function, v->u, FMU_NU, input_min, input_max, first_input) !=
            FMU_OK ||
        check_restored(inst, function, v->p, FMU_NP, parameter_min, parameter_max,
                       first_input + FMU_NU + FMU_NY) != FMU_OK)
        return FMU_ERROR;
    return FMU_OK;
}

fmu_status fmu_deserialize(fmu_instance *inst, const char *function,
                           const unsigned char bytes[], size_t size, void **state) {
    char token[TOKEN_FIELD];
    unsigned words[SERIAL_WORDS];
    double times[4];
    fmu_values v;
    const unsigned char *at = bytes;
    void *target;
    if (!state) return fmu_error(inst, "%s: FMUState is NULL", function);
    if (!bytes) return fmu_error(inst, "%s: serializedState is NULL", function);
    if (size != SERIAL_SIZE)
        return fmu_error(inst, "%s: a serialized state of this FMU has %lu bytes, got %lu",
                         function, (unsigned long)SERIAL_SIZE, (unsigned long)size);
    if (memcmp(at, SERIAL_MAGIC, 8) != 0)
        return fmu_error(inst, "%s: the bytes are not a serialized FMU state of this toolkit",
                         function);
    at += 8;
    memcpy(token, at, TOKEN_FIELD);
    token[TOKEN_FIELD - 1] = '\0';
    at += TOKEN_FIELD;
    if (strcmp(token, FMU_INSTANTIATION_TOKEN) != 0)
        return fmu_error(inst, "%s: the serialized state belongs to another FMU (token %s, this "
                               "FMU has %s)", function, token, FMU_INSTANTIATION_TOKEN);
    memcpy(words, at, sizeof words);
    at += sizeof words;
    if (words[0] != SERIAL_FORMAT || words[4] != FMU_NX || words[5] != FMU_NU ||
        words[6] != FMU_NP)
        return fmu_error(inst, "%s: the serialized state has format %u and sizes %u/%u/%u, "
                               "expected %u and %d/%d/%d", function, words[0], words[4],
                         words[5], words[6], SERIAL_FORMAT, FMU_NX, FMU_NU, FMU_NP);
    if (words[1] != (unsigned)inst->kind)
        return fmu_error(inst, "%s: the serialized state is of a %s instance, this is a %s "
                               "instance", function,
                         words[1] == FMU_MODEL_EXCHANGE ? "Model Exchange" : "Co-Simulation",
                         inst->kind == FMU_MODEL_EXCHANGE ? "Model Exchange" : "Co-Simulation");
    if (words[2] == 0 || words[2] > FMU_MODE_ERROR || (words[2] & (words[2] - 1)) != 0)
        return fmu_error(inst, "%s: the serialized state holds an invalid mode %u", function,
                         words[2]);
    memset(&v, 0, sizeof v);
    v.mode = words[2];
    v.stop_time_defined = words[3] != 0;
    memcpy(times, at, sizeof times);
    at += sizeof times;
    v.time = times[0];
    v.start_time = times[1];
    v.stop_time = times[2];
    v.step = times[3];
    memcpy(v.x, at, FMU_NX * sizeof(double));
    at += FMU_NX * sizeof(double);
    memcpy(v.u, at, FMU_NU * sizeof(double));
    at += FMU_NU * sizeof(double);
    memcpy(v.p, at, FMU_NP * sizeof(double));
    if (FMU_NEV > 0) {
        int k;
        at += FMU_NP * sizeof(double);
        memcpy(v.p + FMU_NP, at, FMU_NREL * sizeof(double));
        at += FMU_NREL * sizeof(double);
        memcpy(v.g_prev, at, FMU_NEV * sizeof(double));
        at += FMU_NEV * sizeof(double);
        memcpy(v.side_ref, at, FMU_NEV * sizeof(double));
        for (k = 0; k < FMU_NEV; k++)
            if (!isfinite(v.g_prev[k]) || (v.side_ref[k] != 0.0 && v.side_ref[k] != 1.0))
                return fmu_error(inst, "%s: the serialized state holds an event indicator "
                                       "reference %g (flag %g)", function, v.g_prev[k],
                                 v.side_ref[k]);
        for (k = 0; k < FMU_NREL; k++)
            if (v.p[FMU_NP + k] != 0.0 && v.p[FMU_NP + k] != 1.0)
                return fmu_error(inst, "%s: the serialized state holds a relation mode %g "
                                       "(0 or 1 expected)", function, v.p[FMU_NP + k]);
    }
    if (check_restored_values(inst, function, &v) != FMU_OK) return FMU_ERROR;
    /* Deserialize into a snapshot: reuse *state if it is ours, else make a new one. */
    target = *state;
    if (target && !find_snapshot(inst, target)) return foreign_state(inst, function);
    {
        fmu_values saved = inst->v;
        fmu_status status;
        inst->v = v;
        status = fmu_get_fmu_state(inst, function, &target);
        inst->v = saved;
        if (status != FMU_OK) return status;
    }
    *state = target;
    return FMU_OK;
}

/* ======================================================================== derivatives */

static fmu_status check_derivative_args(fmu_instance *inst, const char *function,
                                        const unsigned unknowns[], size_t n_unknowns,
                                        const unsigned knowns[], size_t n_knowns,
                                        const double seed[], const double sensitivity[]) {
    size_t i;
    fmu_role role;
    int index;
    if ((n_unknowns > 0 && !unknowns) || (n_knowns > 0 && !knowns))
        return fmu_error(inst, "%s: unknowns or knowns is NULL with a non-zero count", function);
    if (!seed || !sensitivity)
        return fmu_error(inst, "%s: seed or sensitivity is NULL", function);
    for (i = 0; i < n_unknowns; i++) {
        if (!role_of(unknowns[i], &role, &index)) return unknown_vr(inst, function, unknowns[i]);
        if (role != FMU_ROLE_DERIVATIVE && role != FMU_ROLE_OUTPUT && role != FMU_ROLE_STATE)
            return fmu_error(inst, "%s: %s (value reference %u) is %s; unknowns must be "
                                   "state derivatives, outputs or states", function,
                             variable_names[unknowns[i]], unknowns[i], role_phrases[role]);
    }
    for (i = 0; i < n_knowns; i++) {
        if (!role_of(knowns[i], &role, &index)) return unknown_vr(inst, function, knowns[i]);
        if (role != FMU_ROLE_STATE && role != FMU_ROLE_INPUT && role != FMU_ROLE_PARAMETER)
            return fmu_error(inst, "%s: %s (value reference %u) is %s; knowns must be "
                                   "states, inputs or parameters", function,
                             variable_names[knowns[i]], knowns[i], role_phrases[role]);
    }
    return FMU_OK;
}

/* The entry of a known (state, input, parameter) in three vectors indexed like x, u, p. */
static double *known_entry(unsigned vr, double *x, double *u, double *p) {
    fmu_role role;
    int index;
    role_of(vr, &role, &index);
    return role == FMU_ROLE_STATE ? &x[index] : role == FMU_ROLE_INPUT ? &u[index] : &p[index];
}

/* The entry of an unknown (derivative, output, state) in vectors indexed like xdot, y, x. */
static double *unknown_entry(unsigned vr, double *dynamics, double *y, double *x) {
    fmu_role role;
    int index;
    role_of(vr, &role, &index);
    return role == FMU_ROLE_DERIVATIVE ? &dynamics[index]
           : role == FMU_ROLE_OUTPUT   ? &y[index]
                                       : &x[index];
}

fmu_status fmu_directional_derivative(fmu_instance *inst, const char *function,
                                      const unsigned unknowns[], size_t n_unknowns,
                                      const unsigned knowns[], size_t n_knowns,
                                      const double seed[], double sensitivity[]) {
    size_t i;
    if (check_derivative_args(inst, function, unknowns, n_unknowns, knowns, n_knowns, seed,
                              sensitivity) != FMU_OK)
        return FMU_ERROR;
    memset(inst->seed_x, 0, sizeof inst->seed_x);
    memset(inst->seed_u, 0, sizeof inst->seed_u);
    memset(inst->seed_p, 0, sizeof inst->seed_p);
    for (i = 0; i < n_knowns; i++)
        *known_entry(knowns[i], inst->seed_x, inst->seed_u, inst->seed_p) += seed[i];
    clear_io(inst);
    inst->arg[4] = inst->seed_x;
    inst->arg[5] = inst->seed_u;
    inst->arg[6] = inst->seed_p;
    inst->res[0] = inst->out_dynamics;
    inst->res[1] = inst->out_y;
    if (call(inst, FMU_FN_FWD, function, "the forward derivative") != FMU_OK) return FMU_ERROR;
    /* A state as unknown: its derivative with respect to the knowns is its own seed. */
    for (i = 0; i < n_unknowns; i++)
        sensitivity[i] = *unknown_entry(unknowns[i], inst->out_dynamics, inst->out_y,
                                        inst->seed_x);
    return FMU_OK;
}

fmu_status fmu_adjoint_derivative(fmu_instance *inst, const char *function,
                                  const unsigned unknowns[], size_t n_unknowns,
                                  const unsigned knowns[], size_t n_knowns,
                                  const double seed[], double sensitivity[]) {
    size_t i;
    int k;
    if (check_derivative_args(inst, function, unknowns, n_unknowns, knowns, n_knowns, seed,
                              sensitivity) != FMU_OK)
        return FMU_ERROR;
    /* out_dynamics / out_y hold the adjoint seeds; seed_x the direct part of state unknowns. */
    memset(inst->out_dynamics, 0, sizeof inst->out_dynamics);
    memset(inst->out_y, 0, sizeof inst->out_y);
    memset(inst->seed_x, 0, sizeof inst->seed_x);
    for (i = 0; i < n_unknowns; i++)
        *unknown_entry(unknowns[i], inst->out_dynamics, inst->out_y, inst->seed_x) += seed[i];
    clear_io(inst);
    inst->arg[4] = inst->out_dynamics;
    inst->arg[5] = inst->out_y;
    inst->res[0] = inst->bar_x;
    inst->res[1] = inst->bar_u;
    inst->res[2] = inst->bar_p;
    if (call(inst, FMU_FN_ADJ, function, "the adjoint derivative") != FMU_OK) return FMU_ERROR;
    for (k = 0; k < FMU_NX; k++) inst->bar_x[k] += inst->seed_x[k];
    for (i = 0; i < n_knowns; i++)
        sensitivity[i] = *known_entry(knowns[i], inst->bar_x, inst->bar_u, inst->bar_p);
    return FMU_OK;
}

/* ======================================================================= dependencies */

static fmu_status dependency_table(fmu_instance *inst, const char *function, unsigned vr,
                                   const int **count, const int **offset,
                                   const unsigned **list) {
    int initialization = inst->v.mode == FMU_MODE_INITIALIZATION;
    if (vr >= FMU_NVR) return unknown_vr(inst, function, vr);
    *count = initialization ? initial_dependency_count : dependency_count;
    *offset = initialization ? initial_dependency_offset : dependency_offset;
    *list = initialization ? initial_dependency_list : dependency_list;
    if ((*count)[vr] < 0)
        return fmu_error(inst, "%s: %s (value reference %u) is not an unknown of the "
                               "ModelStructure%s", function, variable_names[vr], vr,
                         initialization ? " in Initialization Mode" : "");
    return FMU_OK;
}

fmu_status fmu_dependency_count(fmu_instance *inst, const char *function, unsigned vr,
                                size_t *count) {
    const int *counts, *offsets;
    const unsigned *list;
    if (!count) return fmu_error(inst, "%s: nDependencies is NULL", function);
    if (dependency_table(inst, function, vr, &counts, &offsets, &list) != FMU_OK)
        return FMU_ERROR;
    *count = (size_t)counts[vr];
    return FMU_OK;
}

fmu_status fmu_dependencies(fmu_instance *inst, const char *function, unsigned vr,
                            unsigned independents[], size_t n) {
    const int *counts, *offsets;
    const unsigned *list;
    size_t i;
    if (dependency_table(inst, function, vr, &counts, &offsets, &list) != FMU_OK)
        return FMU_ERROR;
    if (n != (size_t)counts[vr])
        return fmu_error(inst, "%s: %s has %d dependencies, nDependencies is %lu", function,
                         variable_names[vr], counts[vr], (unsigned long)n);
    if (n > 0 && !independents) return fmu_error(inst, "%s: independents is NULL", function);
    for (i = 0; i < n; i++) independents[i] = list[offsets[vr] + (int)i];
    return FMU_OK;
}
