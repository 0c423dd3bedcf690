/* K runs of one structure (toolkit/drivers/batch.c): per run r its start state x0[r], its
   parameters p[r] and its inputs u[r] (held for the whole run), samples 0 .. n-1 of the step
   STEP(t, x, u, p) -> (x_next, y, signals), as toolkit.batch calls it.

   Keeps signal columns cols[0..ncols) of every sample in rec (K x n x ncols) and writes per run
   the last state (the non-finite one after LOOP_NON_FINITE), the status, the sample at fault
   and the compute time [s]. A failing run stops alone; the others go on. */
#include <time.h>

static double loop_now(void) {
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return (double) ts.tv_sec + 1e-9 * (double) ts.tv_nsec;
}

void LOOP_ENTRY(batch)(long K, const double* x0, double t0, double dt, const double* p,
                       const double* u, long n, long ncols, const long* cols, double* x_last,
                       double* rec, int* status, long* bad, double* seconds) {
  loop_work wk;
  double *x_now = (double*) malloc(sizeof(double) * AT_LEAST_1(NX));
  double *x_new = (double*) malloc(sizeof(double) * AT_LEAST_1(NX));
  double *sig = (double*) malloc(sizeof(double) * AT_LEAST_1(NSIG));
  double *swap, *out, t, started;
  long r, k, c;
  int i, mem;
  if (!loop_work_alloc(&wk) || !x_now || !x_new || !sig) {
    for (r = 0; r < K; ++r) { status[r] = LOOP_NO_MEMORY; bad[r] = -1; seconds[r] = 0.0; }
    goto done;
  }
  mem = LOOP_JOIN(STEP, checkout)();
  for (r = 0; r < K; ++r) {
    started = loop_now();
    status[r] = LOOP_OK;
    bad[r] = -1;
    for (i = 0; i < NX; ++i) x_now[i] = x0[(size_t) r * NX + i];
    for (k = 0; k < n; ++k) {
      t = SAMPLE_TIME(t0, k, dt);
      wk.arg[0] = &t;
      wk.arg[1] = x_now;
      wk.arg[2] = NU ? u + (size_t) r * NU : &loop_zero;
      wk.arg[3] = NP ? p + (size_t) r * NP : &loop_zero;
      wk.res[0] = x_new;
      wk.res[1] = 0;
      wk.res[2] = sig;
      if (STEP(wk.arg, wk.res, wk.iw, wk.w, mem)) {
        status[r] = LOOP_STEP_FAILED;
        bad[r] = k;
        break;
      }
      out = rec + ((size_t) r * n + k) * ncols;
      for (c = 0; c < ncols; ++c) out[c] = sig[cols[c]];
      swap = x_now; x_now = x_new; x_new = swap;
      if (!loop_all_finite(x_now, NX)) {
        status[r] = LOOP_NON_FINITE;
        bad[r] = k;
        break;
      }
    }
    for (i = 0; i < NX; ++i) x_last[(size_t) r * NX + i] = x_now[i];
    seconds[r] = loop_now() - started;
  }
  LOOP_JOIN(STEP, release)(mem);
done:
  loop_work_free(&wk); free(x_now); free(x_new); free(sig);
}
