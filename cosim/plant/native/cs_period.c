/* One Co-Simulation period in C, through the FMU's own functions (the pointers fmpy resolved).
 *
 * For each communication step i = 0..L-1 (t_i = (base + i) tau, from integer counters):
 *     set u = values[i]  [FOH: and du/dt = slopes[i], FMI 2.0 fmi2SetRealInputDerivatives, order 1]
 *     i = 0: y[0] = get y
 *     doStep(t_i, tau)
 *     y[i+1] = get y
 * exactly the calls and order of the Python path (cosim/plant/fmu_cs.py), so the results are identical.
 *
 * Returns 0, or the first status above fmi2Warning / fmi3Warning (discard, error, fatal, pending), with
 * the step in *step and the call in *call (0 set u, 1 set du/dt, 2 doStep, 3 get y).  Like the Python path,
 * FMI 3.0 doStep's eventHandlingNeeded / terminateSimulation / earlyReturn flags are not acted on.
 */
#include <stddef.h>
#include <stdbool.h>

typedef int (*set2_fn)(void *, const unsigned int *, size_t, const double *);
typedef int (*get2_fn)(void *, const unsigned int *, size_t, double *);
typedef int (*der2_fn)(void *, const unsigned int *, size_t, const int *, const double *);
typedef int (*step2_fn)(void *, double, double, int);

typedef int (*set3_fn)(void *, const unsigned int *, size_t, const double *, size_t);
typedef int (*get3_fn)(void *, const unsigned int *, size_t, double *, size_t);
typedef int (*step3_fn)(void *, double, double, bool, bool *, bool *, bool *, double *);

#define FAIL(s, c) do { if ((s) > 1) { *step = i; *call = (c); return (s); } } while (0)

int cosim_cs2_period(void *c, set2_fn set_real, get2_fn get_real, der2_fn set_der, step2_fn do_step,
                     unsigned int vr_u, unsigned int vr_y, int L, long long base, double tau,
                     const double *values, const double *slopes, int foh, double *y, int *step, int *call) {
    const int order = 1;
    int i, s;
    for (i = 0; i < L; i++) {
        s = set_real(c, &vr_u, 1, &values[i]); FAIL(s, 0);
        if (foh) { s = set_der(c, &vr_u, 1, &order, &slopes[i]); FAIL(s, 1); }
        if (i == 0) { s = get_real(c, &vr_y, 1, &y[0]); FAIL(s, 3); }
        s = do_step(c, (double)(base + i) * tau, tau, 1); FAIL(s, 2);
        s = get_real(c, &vr_y, 1, &y[i + 1]); FAIL(s, 3);
    }
    return 0;
}

int cosim_cs3_period(void *c, set3_fn set_f64, get3_fn get_f64, step3_fn do_step,
                     unsigned int vr_u, unsigned int vr_y, int L, long long base, double tau,
                     const double *values, double *y, int *step, int *call) {
    bool event = false, terminate = false, early = false;
    double last = 0.0;
    int i, s;
    for (i = 0; i < L; i++) {
        s = set_f64(c, &vr_u, 1, &values[i], 1); FAIL(s, 0);
        if (i == 0) { s = get_f64(c, &vr_y, 1, &y[0], 1); FAIL(s, 3); }
        s = do_step(c, (double)(base + i) * tau, tau, true, &event, &terminate, &early, &last); FAIL(s, 2);
        s = get_f64(c, &vr_y, 1, &y[i + 1], 1); FAIL(s, 3);
    }
    return 0;
}
