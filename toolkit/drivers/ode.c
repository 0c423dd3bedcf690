/* The entry point of the variable-step ODE loop (toolkit/drivers/ode.c); the solvers, the step
   control and the event location are ode_core.c's, pasted in front of this text. */

/* A run through the output times t_out[0..n_out) from x0 at t_out[0]. With u_rows 0 the
   inputs u (NU values) hold for the whole run; with u_rows 1, u has a row per output time and
   row j holds on [t_out[j], t_out[j+1]): each output time is then a time event where the
   integration stops and restarts with the new inputs (a sampled input's zero-order hold).
   dir, terminate: NEV flags of the indicators (see above); rec_t, rec_i, rec_x: room for
   `capacity` event records (the first ones; max_events bounds the count). */
int LOOP_ENTRY(ode)(int method, int u_rows, const double* x0, const double* p, const double* u,
                    long n_out, const double* t_out, double rtol, double atol, double h_init,
                    double hmax, long max_steps, const int* dir, const int* terminate,
                    double min_interval, long max_events, long capacity, double* rec_t,
                    long* rec_i, double* rec_x, double* x_out, double* stats, long* bad) {
  ode_ctx c;
  ode_mem m;
  ode_events ev;
  int i, status = LOOP_OK;
  long next = 0, j, seg;
  double h = h_init;
  *bad = -1;
  for (j = 0; j < ODE_NSTATS; ++j) stats[j] = 0.0;
  if (method != ODE_DOPRI5 && method != ODE_RODAS4) return LOOP_BAD_ARGUMENT;
  if (n_out < 1) return LOOP_OK;
  c.stats = stats;
  c.u = u;
  c.p_ext = (double*) malloc(sizeof(double) * AT_LEAST_1(NP));
  if (!c.p_ext) return LOOP_NO_MEMORY;
  for (j = 0; j < NP; ++j) c.p_ext[j] = p[j];
  c.p = c.p_ext;
  ev.dir = dir;
  ev.terminate = terminate;
  ev.min_interval = min_interval;
  ev.max_events = max_events;
  ev.capacity = capacity;
  ev.n_events = ev.close_in_a_row = 0;
  ev.last_t = t_out[0];
  ev.last_index = -1;
  ev.rec_t = rec_t;
  ev.rec_i = rec_i;
  ev.rec_x = rec_x;
  stats[6] = t_out[0];
  if (!ode_mem_alloc(&m, method) || !loop_work_alloc(&c.wk)) {
    ode_mem_free(&m);
    free(c.p_ext);
    *bad = 0;
    return LOOP_NO_MEMORY;
  }
  c.mem_ode = LOOP_JOIN(ODE, checkout)();
  c.mem_jac = LOOP_JOIN(JAC, checkout)();
  c.mem_evt = LOOP_JOIN(EVT, checkout)();
  c.mem_reset = LOOP_JOIN(RESET, checkout)();
  for (i = 0; i < NX; ++i) m.x[i] = x_out[i] = x0[i];
  if (NEV > 0 && ode_g(&c, t_out[0], m.x, m.g0)) status = LOOP_STEP_FAILED;
  next = 1;
  for (seg = 0; status == LOOP_OK && next < n_out; ++seg) {
    long end = u_rows ? seg + 1 : n_out - 1; /* the segment ends at t_out[end] */
    double t_a = u_rows ? t_out[seg] : t_out[0];
    c.u = u_rows ? u + (size_t) seg * NU : u;
    if (u_rows && NEV > 0 && seg > 0) { /* new inputs: a time event that may fire some */
      for (i = 0; i < NX; ++i) m.xb[i] = m.x[i];
      if (ode_g(&c, t_a, m.xb, m.gb)) { status = LOOP_STEP_FAILED; break; }
      status = ode_fire(&c, &m, &ev, t_a);
      if (status != LOOP_OK) break;
    }
    if (t_out[end] > t_a)
      status = ode_segment(&c, &m, &ev, method, t_a, t_out[end], t_out, n_out, &next, x_out,
                           rtol, atol, hmax, max_steps, &h);
    while (status == LOOP_OK && next <= end && next < n_out) { /* times at the start */
      for (i = 0; i < NX; ++i) x_out[(size_t) next * NX + i] = m.x[i];
      ++next;
    }
  }
  if (status == LOOP_OK && !loop_all_finite(m.x, NX)) status = LOOP_NON_FINITE;
  stats[8] = (double) ev.n_events;
  LOOP_JOIN(ODE, release)(c.mem_ode);
  LOOP_JOIN(JAC, release)(c.mem_jac);
  LOOP_JOIN(EVT, release)(c.mem_evt);
  LOOP_JOIN(RESET, release)(c.mem_reset);
  if (next < n_out) *bad = next;
  loop_work_free(&c.wk);
  ode_mem_free(&m);
  free(c.p_ext);
  return status;
}
