/* One run (toolkit/drivers/run.c): samples k0 .. k0+n-1 of the step STEP(t, x, u, p) ->
   (x_next, y, signals), as toolkit.simulation calls it chunk by chunk.

   u holds n rows of NU inputs (row 0 for sample k0); each sample's NSIG signals go to its row
   of signals_out. x_out_last receives the state after the last sample; after LOOP_NON_FINITE
   it holds that non-finite state, after LOOP_STEP_FAILED the last good one. */
int LOOP_ENTRY(run)(const double* x0, double t0, long k0, double dt, const double* p,
                    const double* u, long n, double* x_out_last, double* signals_out,
                    long* bad) {
  loop_work wk;
  double *x_now = (double*) malloc(sizeof(double) * AT_LEAST_1(NX));
  double *x_new = (double*) malloc(sizeof(double) * AT_LEAST_1(NX));
  double *swap, t;
  long k;
  int i, mem, status = LOOP_OK;
  *bad = -1;
  if (!loop_work_alloc(&wk) || !x_now || !x_new) {
    status = LOOP_NO_MEMORY;
    goto done;
  }
  for (i = 0; i < NX; ++i) x_now[i] = x0[i];
  mem = LOOP_JOIN(STEP, checkout)();
  for (k = 0; k < n; ++k) {
    t = SAMPLE_TIME(t0, k0 + k, dt);
    wk.arg[0] = &t;
    wk.arg[1] = x_now;
    wk.arg[2] = NU ? u + (size_t) k * NU : &loop_zero;
    wk.arg[3] = p;
    wk.res[0] = x_new;
    wk.res[1] = 0; /* external outputs are columns of the signals */
    wk.res[2] = signals_out + (size_t) k * NSIG;
    if (STEP(wk.arg, wk.res, wk.iw, wk.w, mem)) {
      status = LOOP_STEP_FAILED;
      *bad = k;
      break;
    }
    swap = x_now; x_now = x_new; x_new = swap;
    if (!loop_all_finite(x_now, NX)) {
      status = LOOP_NON_FINITE;
      *bad = k;
      break;
    }
  }
  LOOP_JOIN(STEP, release)(mem);
  for (i = 0; i < NX; ++i) x_out_last[i] = x_now[i];
done:
  loop_work_free(&wk); free(x_now); free(x_new);
  return status;
}
