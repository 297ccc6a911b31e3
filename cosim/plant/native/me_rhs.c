/* The Model Exchange right-hand side and root function for CVODE, in C, through the FMU's own functions
 * (the pointers fmpy resolved): a CVRhsFn and a CVRootFn whose user_data is a cosim_me.
 *
 * One evaluation at (t, x) is the calls of the Python path (cosim/plant/fmu_me.py: MeMaster._point), in its
 * order:  SetTime(t); SetContinuousStates(x) (n > 0); SetReal / SetFloat64(u(t)); GetDerivatives or
 * GetEventIndicators.  u(t) is the knot interval's input:
 *     kind 0 (hold DAC):  u = value + slope (t - start)                  (the expression of MeMaster._u)
 *     kind 1 (ideal DAC): u = c0 + sum_{m=1..M} ca[m] cos(m w1 s) + cb[m] sin(m w1 s),  s = t - start
 * The vectors' data come from N_VGetArrayPointer (fmpy's SUNDIALS), so no SUNDIALS header is needed.
 *
 * A status above warning stops the evaluation: discard (FMI: "try a smaller step") is a recoverable error
 * (return 1, CVODE retries with a smaller step), error / fatal / anything else unrecoverable (return -1).
 * The last failure is kept in status / call (0 SetTime, 1 SetContinuousStates, 2 SetReal, 3 GetDerivatives,
 * 4 GetEventIndicators, 5 GetReal, 6 CompletedIntegratorStep) for the Python side to name the FMI function.
 */
#include <math.h>
#include <stdbool.h>
#include <stddef.h>

typedef int (*set_time_fn)(void *, double);
typedef int (*vec_in_fn)(void *, const double *, size_t);
typedef int (*vec_out_fn)(void *, double *, size_t);
typedef int (*set2_fn)(void *, const unsigned int *, size_t, const double *);
typedef int (*set3_fn)(void *, const unsigned int *, size_t, const double *, size_t);
typedef double *(*data_fn)(void *);
typedef int (*get2_fn)(void *, const unsigned int *, size_t, double *);
typedef int (*get3_fn)(void *, const unsigned int *, size_t, double *, size_t);
typedef int (*step2_fn)(void *, int, int *, int *);
typedef int (*step3_fn)(void *, bool, bool *, bool *);

typedef struct {
    void *c;                     /* the FMU instance */
    set_time_fn set_time;
    vec_in_fn set_x;
    void *set_u;                 /* fmi2SetReal (set2_fn) or fmi3SetFloat64 (set3_fn) */
    vec_out_fn get_dx, get_z;
    void *get_y;                 /* fmi2GetReal (get2_fn) or fmi3GetFloat64 (get3_fn) */
    void *completed;             /* fmi2CompletedIntegratorStep (step2_fn) or fmi3's (step3_fn); NULL: not needed */
    data_fn data;                /* N_VGetArrayPointer */
    long long n, nz;
    int fmi3;
    unsigned int vr_u, vr_y;
    int kind, m;                 /* the input, see above */
    double value, slope, start, c0, w1;
    const double *ca, *cb;
    double y;                    /* cosim_me_stop: the output */
    int enter, terminate;        /* cosim_me_stop: completedIntegratorStep's requests */
    int status, call;            /* the last failure (status > warning) and its call */
    long long rhs_evals, root_evals;
} cosim_me;

static int fail(cosim_me *d, int status, int call) {
    d->status = status;
    d->call = call;
    return status == 2 ? 1 : -1;         /* fmi2Discard / fmi3Discard: recoverable */
}

static double input(const cosim_me *d, double t) {
    if (d->kind == 0)
        return d->value + d->slope * (t - d->start);
    /* harmonic m = 1..M at angle m w s: powers of e^{i w s} (one cos and one sin, not 2M; the rotation's
     * rounding grows like m eps, 1e-14 at M = 50, far below any integration tolerance) */
    double s = t - d->start, c1 = cos(d->w1 * s), s1 = sin(d->w1 * s), cm = c1, sm = s1, a = 0.0, b = 0.0;
    for (int m = 0; m < d->m; m++) {
        a += d->ca[m] * cm;
        b += d->cb[m] * sm;
        double next = cm * c1 - sm * s1;
        sm = sm * c1 + cm * s1;
        cm = next;
    }
    return d->c0 + (a + b);
}

/* the FMU at (t, x, u(t)); 0 or the failing status */
static int point(cosim_me *d, double t, const double *x, int *call) {
    int s = d->set_time(d->c, t);
    if (s > 1) { *call = 0; return s; }
    if (d->n > 0) {
        s = d->set_x(d->c, x, (size_t)d->n);
        if (s > 1) { *call = 1; return s; }
    }
    double u = input(d, t);
    s = d->fmi3 ? ((set3_fn)d->set_u)(d->c, &d->vr_u, 1, &u, 1) : ((set2_fn)d->set_u)(d->c, &d->vr_u, 1, &u);
    if (s > 1) { *call = 2; return s; }
    return 0;
}

int cosim_me_rhs(double t, void *y, void *ydot, void *user_data) {
    cosim_me *d = (cosim_me *)user_data;
    double *dx = d->data(ydot);
    int call = 0, s;
    d->rhs_evals++;
    if (d->n == 0) {             /* no continuous states: CVODE integrates one dummy state, dx = 0 */
        dx[0] = 0.0;
        return 0;
    }
    s = point(d, t, d->data(y), &call);
    if (s) return fail(d, s, call);
    s = d->get_dx(d->c, dx, (size_t)d->n);
    return s > 1 ? fail(d, s, 3) : 0;
}

int cosim_me_roots(double t, void *y, double *z, void *user_data) {
    cosim_me *d = (cosim_me *)user_data;
    int call = 0, s;
    d->root_evals++;
    s = point(d, t, d->data(y), &call);
    if (s) return fail(d, s, call);
    s = d->get_z(d->c, z, (size_t)d->nz);
    return s > 1 ? fail(d, s, 4) : 0;
}

/* the master's own point (MeMaster.at): the FMU at (t, x of the N_Vector y, u(t)); 0 or the failing status */
int cosim_me_at(cosim_me *d, double t, void *y) {
    int call = 0, s = point(d, t, d->data(y), &call);
    if (s) { d->status = s; d->call = call; }
    return s;
}

/* After the point is set: [want_y] y = GetReal(vr_y), then [want_completed, completed set]
 * completedIntegratorStep(noSetFMUStatePriorToCurrentPoint = true) into enter / terminate.  0 or the failing
 * status, recorded with its call. */
static int read_and_complete(cosim_me *d, int want_y, int want_completed) {
    int s = 0, call = 0;
    if (want_y) {
        s = d->fmi3 ? ((get3_fn)d->get_y)(d->c, &d->vr_y, 1, &d->y, 1) : ((get2_fn)d->get_y)(d->c, &d->vr_y, 1, &d->y);
        if (s > 1) { call = 5; goto failed; }
    }
    if (want_completed && d->completed) {
        if (d->fmi3) {
            bool enter = false, terminate = false;
            s = ((step3_fn)d->completed)(d->c, true, &enter, &terminate);
            d->enter = enter; d->terminate = terminate;
        } else
            s = ((step2_fn)d->completed)(d->c, 1, &d->enter, &d->terminate);
        if (s > 1) { call = 6; goto failed; }
    }
    return 0;
failed:
    d->status = s; d->call = call;
    return s;
}

/* The master at a stop of the integration (MeMaster.stop): the FMU at (t, x of the N_Vector y, u(t)), then
 * [want_y] y = GetReal(vr_y), then [completed set] completedIntegratorStep(noSetFMUStatePriorToCurrentPoint
 * = true) into enter / terminate -- the Python path's calls in its order.  0 or the failing status. */
int cosim_me_stop(cosim_me *d, double t, void *y, int want_y) {
    int call = 0, s = point(d, t, d->data(y), &call);
    d->enter = d->terminate = 0;
    if (s) goto failed;
    return read_and_complete(d, want_y, 1);
failed:
    d->status = s; d->call = call;
    return s;
}

/* One evaluation for the master's own steps (cosim/plant/me_exponential.py): the FMU at (t, x, u(t)), dx =
 * GetDerivatives, then [want_y] y = GetReal(vr_y) and [want_completed, completed set] completedIntegratorStep
 * into enter / terminate, as cosim_me_stop.  x and dx are plain arrays of n doubles.  0 or the failing status. */
int cosim_me_f(cosim_me *d, double t, const double *x, double *dx, int want_y, int want_completed) {
    int call = 0, s = point(d, t, x, &call);
    d->enter = d->terminate = 0;
    d->rhs_evals++;
    if (s) goto failed;
    s = d->get_dx(d->c, dx, (size_t)d->n);
    if (s > 1) { call = 3; goto failed; }
    return read_and_complete(d, want_y, want_completed);
failed:
    d->status = s; d->call = call;
    return s;
}

/* f at (t, x, u) for a given u (the hold's value, no slope): the evaluation of the knot steps */
static int f_at(cosim_me *d, double t, const double *x, double u, double *dx, int want_y, int want_completed) {
    d->kind = 0; d->value = u; d->slope = 0.0; d->start = t;
    return cosim_me_f(d, t, x, dx, want_y, want_completed);
}

/* The exponential knot steps of cosim/plant/me_exponential.py (KnotExponential.step, the same arithmetic in the
 * same order) over knots first .. first+count-1 of a hold program (values, slopes; knot i starts at t0 + i tau and
 * lasts tau):  x_end = x + P1 f0 + P2b s;  f_end = f(t + tau, x_end, v + s tau) with y (and
 * completedIntegratorStep);  accepted iff sum((tau/2 * defect / (rtol max(|x_end|, |x|) + atol))^2) <= n, defect =
 * f_end - (f0 + J (x_end - x) + b s tau).  x, f0 (f0_valid: f0 = f(t, x, u_prev)) and u_prev are carried in and
 * out; y_out[k] is y at the end of the k-th knot done.  Returns the knots done; *why: 0 all, 1 the next was
 * rejected, or the FMU discarded its end point (x, f0 as at its start), 2 completedIntegratorStep asked for an event, 3 terminate, -1 an FMI failure
 * (status, call).  work: 3 n doubles. */
int cosim_me_knots(cosim_me *d, int first, int count, double t0, double tau, const double *values,
                   const double *slopes, const double *P1, const double *P2b, const double *J, const double *b,
                   double rtol, double atol, double *x, double *f0, int *f0_valid, double *u_prev, double *y_out,
                   int want_completed, double *work, int *why) {
    int n = (int)d->n, k = 0;
    double *x_end = work, *f_end = work + n, *dxs = work + 2 * n;
    const double eps4 = 4.0 * 2.220446049250313e-16;
    *why = 0;
    for (int i = first; i < first + count; i++, k++) {
        double t = t0 + (double)i * tau, v = values[i], s = slopes[i];
        if (!*f0_valid || fabs(v - *u_prev) > eps4 * fmax(fabs(v), 1.0)) {
            if (f_at(d, t, x, v, f0, 0, 0)) { *why = -1; return k; }
            *f0_valid = 1; *u_prev = v;
        }
        for (int r = 0; r < n; r++) {
            double acc = 0.0;
            for (int c = 0; c < n; c++) acc += P1[r * n + c] * f0[c];
            x_end[r] = x[r] + acc + P2b[r] * s;
        }
        int st = f_at(d, t + tau, x_end, v + s * tau, f_end, 1, want_completed);
        if (st == 2) { d->status = 0; *why = 1; return k; }     /* discard: "try a smaller step" = a rejection */
        if (st) { *why = -1; return k; }
        for (int r = 0; r < n; r++) dxs[r] = x_end[r] - x[r];
        double sum = 0.0;
        for (int r = 0; r < n; r++) {
            double lin = 0.0;
            for (int c = 0; c < n; c++) lin += J[r * n + c] * dxs[c];
            double defect = f_end[r] - (f0[r] + lin + b[r] * (s * tau));
            double w = rtol * fmax(fabs(x_end[r]), fabs(x[r])) + atol;
            double q = 0.5 * tau * defect / w;
            sum += q * q;
        }
        if (!(sum <= (double)n)) { *why = 1; return k; }
        y_out[k] = d->y;
        for (int r = 0; r < n; r++) { x[r] = x_end[r]; f0[r] = f_end[r]; }
        *u_prev = v + s * tau;
        if (d->terminate) { *why = 3; return k + 1; }
        if (d->enter) { *why = 2; return k + 1; }
    }
    return k;
}

/* u(t) as the kernel computes it, for tests */
double cosim_me_input(const cosim_me *d, double t) { return input(d, t); }
