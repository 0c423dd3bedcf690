/* A diagram run with a variable-step solver (toolkit/drivers/hybrid.c): samples k0 .. k0+n-1 at
   t_k = t0 + k*dt, the sampled blocks at each sample instant, the continuous states integrated
   between the instants by the solvers of ode_core.c (pasted in front of this text).

   Roles: SAMPLE(t, x, u, p) -> (x_next, y, signals, v) is the diagram at a sample instant:
   x_next the full state after the instant with the discrete states updated and the continuous
   ones as they were, the signals at t_k, and v the values the continuous part holds until the
   next instant (zero-order hold: the outputs of sampled blocks and external inputs, and the
   state at t_k). ODE(t, xc, v, p) -> xc' is the continuous part (NX here is the number of
   continuous states, NU the size of v), JAC its Jacobian (rodas4). EVT and RESET are the
   continuous part's events (NEV of them, located and fired as ode_core.c does; dir and
   terminate per indicator, min_interval and max_events its Zeno and count rules). The sample
   instants are time events already: the solver starts each interval afresh with the new v,
   its indicators judged from their values with it (an indicator that moves only because a
   held input jumps at an instant does not fire there). The first `capacity` events of the
   call are recorded as ode.c records them (rec_t, rec_i, rec_x: the instant, the indicator,
   the continuous states before and after); stats[8] counts them all.

   The prologue defines NXF (the diagram's full state) and NUF (its external inputs) besides the
   sizes of the ODE. cont[0..n_cont) are the indices of the continuous states in the full state.
   carry[0..4) is what one call leaves the next of the same run: the step to try first (0:
   the solver chooses; on return, the step to try next), the count of close event instants in
   a row, the last event's instant and indicator (-1: none yet). A run split into calls passes
   it on, so its steps, events and bits do not depend on the split.
   stats: the ODE_NSTATS counters of ode_core.c, summed over the samples of the call (the time
   reached and the last step as they are at its end). Returns like run.c (*bad the sample at
   fault), or a variable-step status of ode_core.c: after LOOP_TERMINATED or LOOP_ZENO (not
   errors) x_out_last holds the state at the instant the run ended, in sample *bad. */
int LOOP_ENTRY(hybrid)(int method, const double* x0, double t0, long k0, double dt,
                       const double* p, const double* u, long n, long n_cont, const long* cont,
                       double rtol, double atol, double* carry, double hmax, long max_steps,
                       const int* dir, const int* terminate, double min_interval,
                       long max_events, long capacity, double* rec_t, long* rec_i,
                       double* rec_x, double* x_out_last, double* signals_out,
                       double* stats, long* bad) {
  ode_ctx c;
  ode_mem m;
  ode_events ev;
  double *x_now = (double*) malloc(sizeof(double) * AT_LEAST_1(NXF));
  double *x_new = (double*) malloc(sizeof(double) * AT_LEAST_1(NXF));
  double *v = (double*) malloc(sizeof(double) * AT_LEAST_1(NU));
  double *scratch = (double*) malloc(sizeof(double) * 2 * AT_LEAST_1(NX));
  double *swap, t, t_out[2], h = carry[0];
  long k, j, next;
  int i, mem, status = LOOP_OK, have_mem;
  *bad = -1;
  for (j = 0; j < ODE_NSTATS; ++j) stats[j] = 0.0;
  if (method != ODE_DOPRI5 && method != ODE_RODAS4) status = LOOP_BAD_ARGUMENT;
  if (n_cont != NX) status = LOOP_BAD_ARGUMENT;
  c.stats = stats;
  c.u = v;
  c.p_ext = (double*) malloc(sizeof(double) * AT_LEAST_1(NP));
  ev.dir = dir;
  ev.terminate = terminate;
  ev.min_interval = min_interval;
  ev.max_events = max_events;
  ev.capacity = capacity;
  ev.n_events = 0;
  ev.close_in_a_row = (long) carry[1];
  ev.last_t = carry[2];
  ev.last_index = (int) carry[3];
  ev.rec_t = rec_t;
  ev.rec_i = rec_i;
  ev.rec_x = rec_x;
  have_mem = ode_mem_alloc(&m, method);
  if (!loop_work_alloc(&c.wk) || !have_mem || !x_now || !x_new || !v || !scratch || !c.p_ext) {
    status = LOOP_NO_MEMORY;
    *bad = 0;
    goto done;
  }
  if (status != LOOP_OK) goto done;
  for (j = 0; j < NP; ++j) c.p_ext[j] = p[j];
  c.p = c.p_ext;
  for (i = 0; i < NXF; ++i) x_now[i] = x0[i];
  mem = LOOP_JOIN(SAMPLE, checkout)();
  c.mem_ode = LOOP_JOIN(ODE, checkout)();
  c.mem_jac = LOOP_JOIN(JAC, checkout)();
  c.mem_evt = LOOP_JOIN(EVT, checkout)();
  c.mem_reset = LOOP_JOIN(RESET, checkout)();
  for (k = 0; k < n; ++k) {
    t = SAMPLE_TIME(t0, k0 + k, dt);
    c.wk.arg[0] = &t;
    c.wk.arg[1] = x_now;
    c.wk.arg[2] = NUF ? u + (size_t) k * NUF : &loop_zero;
    c.wk.arg[3] = p;
    c.wk.res[0] = x_new;
    c.wk.res[1] = 0; /* external outputs are columns of the signals */
    c.wk.res[2] = signals_out + (size_t) k * NSIG;
    c.wk.res[3] = v;
    if (SAMPLE(c.wk.arg, c.wk.res, c.wk.iw, c.wk.w, mem)) {
      status = LOOP_STEP_FAILED;
      *bad = k;
      break;
    }
    if (NX > 0) {
      /* the continuous part over [t_k, t_k+1] with v held; the interval's end is computed
         like every sample time, so both loops meet the same instants */
      t_out[0] = t;
      t_out[1] = SAMPLE_TIME(t0, k0 + k + 1, dt);
      for (i = 0; i < NX; ++i) m.x[i] = x_now[cont[i]];
      if (NEV > 0 && ode_g(&c, t_out[0], m.x, m.g0)) {
        status = LOOP_STEP_FAILED;
        *bad = k;
        break;
      }
      next = 1;
      status = ode_segment(&c, &m, &ev, method, t_out[0], t_out[1], t_out, 2, &next, scratch,
                           rtol, atol, hmax, max_steps, &h);
      for (i = 0; i < NX; ++i) x_new[cont[i]] = m.x[i];
      if (status != LOOP_OK) { /* an error, or an event that ended the run: its state kept */
        *bad = k;
        swap = x_now; x_now = x_new; x_new = swap;
        break;
      }
    }
    swap = x_now; x_now = x_new; x_new = swap;
    if (!loop_all_finite(x_now, NXF)) {
      status = LOOP_NON_FINITE;
      *bad = k;
      break;
    }
  }
  LOOP_JOIN(SAMPLE, release)(mem);
  LOOP_JOIN(ODE, release)(c.mem_ode);
  LOOP_JOIN(JAC, release)(c.mem_jac);
  LOOP_JOIN(EVT, release)(c.mem_evt);
  LOOP_JOIN(RESET, release)(c.mem_reset);
  for (i = 0; i < NXF; ++i) x_out_last[i] = x_now[i];
  carry[0] = h;
  carry[1] = (double) ev.close_in_a_row;
  carry[2] = ev.last_t;
  carry[3] = (double) ev.last_index;
done:
  stats[8] = (double) ev.n_events;
  loop_work_free(&c.wk);
  ode_mem_free(&m);
  free(x_now); free(x_new); free(v); free(scratch); free(c.p_ext);
  return status;
}
