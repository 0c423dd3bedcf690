/* Forward-mode sensitivities of a run (toolkit/drivers/sensitivity_tangent.c): samples carry
   the tangent dx (NX x ND, column-major) of the state for ND parameter directions (compiled
   into TANGENT(t, x, u, p, dx, dp) -> (x_next, dx_next, signals, dsignals); dp holds the seed
   of each direction), as toolkit.sensitivity calls it. The prologue defines ND; u holds the
   inputs of the whole run (row k for sample k). */
#define INPUT_ROW(k) (NU ? u + (size_t) (k) * NU : &loop_zero)

/* Samples k0..k0+n-1: metric columns into g_out (n x m), their tangents into dg_out
   (n x m x ND); LOOP_NON_FINITE when the state or its tangent became non-finite. */
int LOOP_ENTRY(sens_tangent)(const double* x0, const double* dx0, double t0, long k0, double dt,
                             const double* p, const double* u, long n, const double* dp,
                             const long* cols, long m, double* x_last, double* dx_last,
                             double* g_out, double* dg_out, long* bad) {
  loop_work wk;
  double *x = (double*) malloc(sizeof(double) * AT_LEAST_1(NX));
  double *xn = (double*) malloc(sizeof(double) * AT_LEAST_1(NX));
  double *dx = (double*) malloc(sizeof(double) * AT_LEAST_1(NX * ND));
  double *dxn = (double*) malloc(sizeof(double) * AT_LEAST_1(NX * ND));
  double *sig = (double*) malloc(sizeof(double) * AT_LEAST_1(NSIG));
  double *dsig = (double*) malloc(sizeof(double) * AT_LEAST_1(NSIG * ND));
  double *swap, t;
  long k, kk, j, d;
  int mem, status = LOOP_OK;
  *bad = -1;
  if (!loop_work_alloc(&wk) || !x || !xn || !dx || !dxn || !sig || !dsig) {
    status = LOOP_NO_MEMORY;
    goto done;
  }
  memcpy(x, x0, sizeof(double) * NX);
  memcpy(dx, dx0, sizeof(double) * NX * ND);
  mem = LOOP_JOIN(TANGENT, checkout)();
  for (k = 0; k < n; ++k) {
    kk = k0 + k;
    t = SAMPLE_TIME(t0, kk, dt);
    wk.arg[0] = &t; wk.arg[1] = x; wk.arg[2] = INPUT_ROW(kk); wk.arg[3] = p;
    wk.arg[4] = dx; wk.arg[5] = dp;
    wk.res[0] = xn; wk.res[1] = dxn; wk.res[2] = sig; wk.res[3] = dsig;
    if (TANGENT(wk.arg, wk.res, wk.iw, wk.w, mem)) { status = LOOP_STEP_FAILED; *bad = k; break; }
    for (j = 0; j < m; ++j) {
      g_out[(size_t) k * m + j] = sig[cols[j]];
      for (d = 0; d < ND; ++d)
        dg_out[((size_t) k * m + j) * ND + d] = dsig[(size_t) d * NSIG + cols[j]];
    }
    swap = x; x = xn; xn = swap;
    swap = dx; dx = dxn; dxn = swap;
    if (!loop_all_finite(x, NX) || !loop_all_finite(dx, NX * ND)) {
      status = LOOP_NON_FINITE;
      *bad = k;
      break;
    }
  }
  LOOP_JOIN(TANGENT, release)(mem);
  memcpy(x_last, x, sizeof(double) * NX);
  memcpy(dx_last, dx, sizeof(double) * NX * ND);
done:
  loop_work_free(&wk); free(x); free(xn); free(dx); free(dxn); free(sig); free(dsig);
  return status;
}
