/* Shared part of every loop driver (toolkit/drivers/common.c, pasted in front of each loop).

   The prologue toolkit.drivers writes above this text defines
     LOOP_PREFIX          the prefix of every exported function (the diagram's C name)
     LOOP_FUNCTIONS(X)    X(f) for every generated CasADi Function f the loops call
     LOOP_HEADER          the header of the generated Functions, as "NAME.h"
     NX, NU, NP, NSIG     sizes of the state, the inputs, the parameters and the signals
   and the role macros of the loop (STEP, ADJOINT, ...: the C names of its Functions).
   The driver ABI, for every loop:
     - exported names are LOOP_PREFIX##_##entry (LOOP_ENTRY(entry));
     - a loop returns (or writes per run) a status: LOOP_OK, LOOP_NON_FINITE (a state, or a
       derivative it carries, became NaN or Inf), LOOP_STEP_FAILED (a Function reported an
       error), LOOP_NO_MEMORY, and those of the variable-step loop below;
     - *bad names the sample at fault, counted from the first sample of the call (-1: none).
   Sample k is at time t0 + k*dt (computed, not accumulated: any chunking gives the same
   bits). */
#define _POSIX_C_SOURCE 199309L /* clock_gettime, before any system header */
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include LOOP_HEADER

#define LOOP_OK 0
#define LOOP_NON_FINITE 1
#define LOOP_STEP_FAILED 2
#define LOOP_NO_MEMORY (-1)
/* the variable-step loop's (ode.c) besides */
#define LOOP_TOO_MANY_STEPS 3
#define LOOP_STEP_TOO_SMALL 4
#define LOOP_SINGULAR 5
#define LOOP_BAD_ARGUMENT 6
#define LOOP_TERMINATED 7     /* an event asked to end the run (not an error) */
#define LOOP_ZENO 8           /* events accumulate: ZENO_COUNT intervals below min_interval */
#define LOOP_CHATTERING 9     /* the event iteration did not settle in EVENT_ITERATIONS */
#define LOOP_TOO_MANY_EVENTS 10

#define LOOP_PASTE(a, b) a##_##b
#define LOOP_JOIN(a, b) LOOP_PASTE(a, b)
#define LOOP_ENTRY(entry) LOOP_JOIN(LOOP_PREFIX, entry)
#define AT_LEAST_1(n) ((n) > 1 ? (n) : 1)
#define SAMPLE_TIME(t0, k, dt) ((t0) + (double) (k) * (dt))

/* The work arrays of the generated Functions: one set, large enough for each of them. */
typedef struct {
  const casadi_real** arg;
  casadi_real** res;
  casadi_int* iw;
  casadi_real* w;
} loop_work;

static void loop_grow(casadi_int* have, casadi_int need) {
  if (need > *have) *have = need;
}

#define LOOP_WORK_SIZE(f)                                   \
  {                                                         \
    casadi_int a2 = 0, r2 = 0, i2 = 0, w2 = 0;              \
    f##_work(&a2, &r2, &i2, &w2);                           \
    loop_grow(&a, a2); loop_grow(&r, r2);                   \
    loop_grow(&i, i2); loop_grow(&w, w2);                   \
  }

/* 1 when every work array could be allocated (loop_work_free frees what was). */
static int loop_work_alloc(loop_work* wk) {
  casadi_int a = 8, r = 4, i = 1, w = 1;
  LOOP_FUNCTIONS(LOOP_WORK_SIZE)
  wk->arg = (const casadi_real**) malloc(sizeof(casadi_real*) * (size_t) a);
  wk->res = (casadi_real**) malloc(sizeof(casadi_real*) * (size_t) r);
  wk->iw = (casadi_int*) malloc(sizeof(casadi_int) * (size_t) i);
  wk->w = (casadi_real*) malloc(sizeof(casadi_real) * (size_t) w);
  return wk->arg && wk->res && wk->iw && wk->w;
}

static void loop_work_free(loop_work* wk) {
  free(wk->arg); free(wk->res); free(wk->iw); free(wk->w);
}

/* 1 when v[0..n) are all finite. x - x is 0 for finite x and NaN for NaN or Inf, and NaN
   survives a sum: one cheap, branch-free pass (four accumulators to keep the adds
   independent). */
static inline int loop_all_finite(const double* v, long n) {
  double acc[4] = {0.0, 0.0, 0.0, 0.0};
  long i;
  for (i = 0; i + 3 < n; i += 4) {
    acc[0] += v[i] - v[i];
    acc[1] += v[i + 1] - v[i + 1];
    acc[2] += v[i + 2] - v[i + 2];
    acc[3] += v[i + 3] - v[i + 3];
  }
  for (; i < n; ++i) acc[0] += v[i] - v[i];
  return acc[0] + acc[1] + acc[2] + acc[3] == 0.0;
}

static const double loop_zero = 0.0;
