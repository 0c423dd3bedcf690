/* Adjoint sensitivities of a run (toolkit/drivers/sensitivity_adjoint.c): a forward pass that
   keeps checkpoints and a backward pass, with STEP(t, x, u, p) -> (x_next, y, signals) and
   ADJOINT(t, x, u, p, lam, mu) -> ((d x_next/dx)^T lam + (d s/dx)^T mu,
   (d x_next/dp)^T lam + (d s/dp)^T mu), as toolkit.sensitivity calls them.
   u holds the inputs of the whole run (row k for sample k). */
#define INPUT_ROW(k) (NU ? u + (size_t) (k) * NU : &loop_zero)

/* Forward pass: samples k0..k0+n-1; metric columns into g_out (n x m); x_k into ck[k / stride]
   for every k that is a multiple of stride. */
int LOOP_ENTRY(sens_forward)(const double* x0, double t0, long k0, double dt, const double* p,
                             const double* u, long n, const long* cols, long m, long stride,
                             double* ck, double* x_last, double* g_out, long* bad) {
  loop_work wk;
  double *x = (double*) malloc(sizeof(double) * AT_LEAST_1(NX));
  double *xn = (double*) malloc(sizeof(double) * AT_LEAST_1(NX));
  double *sig = (double*) malloc(sizeof(double) * AT_LEAST_1(NSIG));
  double *swap, t;
  long k, kk, j;
  int mem, status = LOOP_OK;
  *bad = -1;
  if (!loop_work_alloc(&wk) || !x || !xn || !sig) { status = LOOP_NO_MEMORY; goto done; }
  memcpy(x, x0, sizeof(double) * NX);
  mem = LOOP_JOIN(STEP, checkout)();
  for (k = 0; k < n; ++k) {
    kk = k0 + k;
    if (kk % stride == 0) memcpy(ck + (size_t) (kk / stride) * NX, x, sizeof(double) * NX);
    t = SAMPLE_TIME(t0, kk, dt);
    wk.arg[0] = &t; wk.arg[1] = x; wk.arg[2] = INPUT_ROW(kk); wk.arg[3] = p;
    wk.res[0] = xn; wk.res[1] = 0; wk.res[2] = sig;
    if (STEP(wk.arg, wk.res, wk.iw, wk.w, mem)) { status = LOOP_STEP_FAILED; *bad = k; break; }
    for (j = 0; j < m; ++j) g_out[(size_t) k * m + j] = sig[cols[j]];
    swap = x; x = xn; xn = swap;
    if (!loop_all_finite(x, NX)) { status = LOOP_NON_FINITE; *bad = k; break; }
  }
  LOOP_JOIN(STEP, release)(mem);
  memcpy(x_last, x, sizeof(double) * NX);
done:
  loop_work_free(&wk); free(x); free(xn); free(sig);
  return status;
}

/* Backward pass over samples k_hi-1 down to k_lo (k_lo a multiple of stride; *bad counts from
   k_lo): per segment of stride samples, recompute its states from the checkpoint, then
   lam <- (d step/dx)^T lam + (d s_k/dx)^T mu_k and gp += (d step/dp)^T lam + (d s_k/dp)^T mu_k,
   where mu_k scatters the seed row k (m values) into the metric columns. lam and gp are
   carried in and out. */
int LOOP_ENTRY(sens_backward)(const double* ck, long stride, double t0, double dt,
                              const double* p, const double* u, long k_lo, long k_hi,
                              const long* cols, long m, const double* seed, double* lam,
                              double* gp, long* bad) {
  loop_work wk;
  double *seg = (double*) malloc(sizeof(double) * AT_LEAST_1(NX) * (size_t) stride);
  double *mu = (double*) calloc(AT_LEAST_1(NSIG), sizeof(double));
  double *sig = (double*) malloc(sizeof(double) * AT_LEAST_1(NSIG));
  double *lam_new = (double*) malloc(sizeof(double) * AT_LEAST_1(NX));
  double *gp_k = (double*) malloc(sizeof(double) * AT_LEAST_1(NP));
  double t;
  long a, b, k, j;
  int mem_step, mem_adj, status = LOOP_OK;
  *bad = -1;
  if (!loop_work_alloc(&wk) || !seg || !mu || !sig || !lam_new || !gp_k) {
    status = LOOP_NO_MEMORY;
    goto done;
  }
  mem_step = LOOP_JOIN(STEP, checkout)();
  mem_adj = LOOP_JOIN(ADJOINT, checkout)();
  for (a = ((k_hi - 1) / stride) * stride; a >= k_lo && status == LOOP_OK; a -= stride) {
    b = a + stride < k_hi ? a + stride : k_hi;
    memcpy(seg, ck + (size_t) (a / stride) * NX, sizeof(double) * NX);
    for (k = a; k < b - 1; ++k) {
      t = SAMPLE_TIME(t0, k, dt);
      wk.arg[0] = &t; wk.arg[1] = seg + (size_t) (k - a) * NX; wk.arg[2] = INPUT_ROW(k);
      wk.arg[3] = p;
      wk.res[0] = seg + (size_t) (k - a + 1) * NX; wk.res[1] = 0; wk.res[2] = sig;
      if (STEP(wk.arg, wk.res, wk.iw, wk.w, mem_step)) {
        status = LOOP_STEP_FAILED; *bad = k - k_lo; break;
      }
    }
    for (k = b - 1; k >= a && status == LOOP_OK; --k) {
      for (j = 0; j < m; ++j) mu[cols[j]] = seed[(size_t) k * m + j];
      t = SAMPLE_TIME(t0, k, dt);
      wk.arg[0] = &t; wk.arg[1] = seg + (size_t) (k - a) * NX; wk.arg[2] = INPUT_ROW(k);
      wk.arg[3] = p; wk.arg[4] = lam; wk.arg[5] = mu;
      wk.res[0] = lam_new; wk.res[1] = gp_k;
      if (ADJOINT(wk.arg, wk.res, wk.iw, wk.w, mem_adj)) {
        status = LOOP_STEP_FAILED; *bad = k - k_lo; break;
      }
      for (j = 0; j < m; ++j) mu[cols[j]] = 0.0;
      for (j = 0; j < NP; ++j) gp[j] += gp_k[j];
      memcpy(lam, lam_new, sizeof(double) * NX);
      if (!loop_all_finite(lam, NX) || !loop_all_finite(gp_k, NP)) {
        status = LOOP_NON_FINITE; *bad = k - k_lo;
      }
    }
  }
  LOOP_JOIN(ADJOINT, release)(mem_adj);
  LOOP_JOIN(STEP, release)(mem_step);
done:
  loop_work_free(&wk); free(seg); free(mu); free(sig); free(lam_new); free(gp_k);
  return status;
}
