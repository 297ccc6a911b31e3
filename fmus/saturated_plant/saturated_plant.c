/* Saturated plant: the paper's plant behind an input saturation, FMI 2.0 CS + ME.
 *
 *   xdot = A x + b sat(u),  sat(u) = min(max(u, -umax), umax),  y = c^T x,
 *   A = [[0, 1], [-50, -15]], b = [0, 1], c = [-5, 1]  ((s - 5)/((s + 5)(s + 10))).
 *
 * Co-Simulation integrates with classical RK4 on sub-steps of at most 1e-3 s; the input may ramp
 * (fmi2SetRealInputDerivatives, order 1) from the value set at the step start.
 * Value references: 0 u, 1 y, 2 x1, 3 x2, 4 der(x1), 5 der(x2), 6 umax.
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include "fmi2Functions.h"

typedef struct {
    double t, x[2], u, du, t_u, umax;
    int initialized;
    fmi2CallbackFunctions cb;
    char name[64];
} Model;

static double sat(const Model *m, double u) { return u > m->umax ? m->umax : (u < -m->umax ? -m->umax : u); }
static double input_at(const Model *m, double t) { return m->u + m->du * (t - m->t_u); }
static void deriv(const Model *m, const double *x, double u, double *dx) {
    dx[0] = x[1];
    dx[1] = -50.0 * x[0] - 15.0 * x[1] + sat(m, u);
}
static double output(const Model *m) { return -5.0 * m->x[0] + m->x[1]; }

static fmi2Status fail(Model *m, const char *fn, const char *why) {
    if (m && m->cb.logger) m->cb.logger(m->cb.componentEnvironment, m->name, fmi2Error, "logStatusError", "%s: %s", fn, why);
    return fmi2Error;
}

FMI2_Export const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
FMI2_Export const char *fmi2GetVersion(void) { return fmi2Version; }
FMI2_Export fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]) { return fmi2OK; }

FMI2_Export fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String res,
                                          const fmi2CallbackFunctions *cb, fmi2Boolean visible, fmi2Boolean log) {
    Model *m = calloc(1, sizeof(Model));
    if (!m) return NULL;
    m->cb = *cb;
    strncpy(m->name, name ? name : "", sizeof m->name - 1);
    m->umax = 1.0;
    return m;
}
FMI2_Export void fmi2FreeInstance(fmi2Component c) { free(c); }
FMI2_Export fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tol, fmi2Real tl, fmi2Real t0, fmi2Boolean st, fmi2Real t1) {
    ((Model *)c)->t = t0; return fmi2OK;
}
FMI2_Export fmi2Status fmi2EnterInitializationMode(fmi2Component c) { return fmi2OK; }
FMI2_Export fmi2Status fmi2ExitInitializationMode(fmi2Component c) { ((Model *)c)->initialized = 1; return fmi2OK; }
FMI2_Export fmi2Status fmi2Terminate(fmi2Component c) { return fmi2OK; }
FMI2_Export fmi2Status fmi2Reset(fmi2Component c) {
    Model *m = c; double umax = 1.0; fmi2CallbackFunctions cb = m->cb; char name[64]; memcpy(name, m->name, 64);
    memset(m, 0, sizeof *m); m->cb = cb; memcpy(m->name, name, 64); m->umax = umax; return fmi2OK;
}

FMI2_Export fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    Model *m = c; double dx[2];
    for (size_t i = 0; i < n; i++) {
        switch (vr[i]) {
        case 0: v[i] = input_at(m, m->t); break;
        case 1: v[i] = output(m); break;
        case 2: case 3: v[i] = m->x[vr[i] - 2]; break;
        case 4: case 5: deriv(m, m->x, input_at(m, m->t), dx); v[i] = dx[vr[i] - 4]; break;
        case 6: v[i] = m->umax; break;
        default: return fail(m, "fmi2GetReal", "unknown value reference");
        }
    }
    return fmi2OK;
}
FMI2_Export fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    Model *m = c;
    for (size_t i = 0; i < n; i++) {
        if (!isfinite(v[i])) return fail(m, "fmi2SetReal", "value is not finite");
        switch (vr[i]) {
        case 0: m->u = v[i]; m->du = 0.0; m->t_u = m->t; break;
        case 2: case 3:
            if (m->initialized) return fail(m, "fmi2SetReal", "the state is set only before initialisation (start value)");
            m->x[vr[i] - 2] = v[i]; break;
        case 6:
            if (m->initialized) return fail(m, "fmi2SetReal", "umax is fixed after initialisation");
            if (v[i] <= 0) return fail(m, "fmi2SetReal", "umax must be > 0");
            m->umax = v[i]; break;
        default: return fail(m, "fmi2SetReal", "variable cannot be set");
        }
    }
    return fmi2OK;
}
#define UNSUPPORTED(sig, fn) FMI2_Export fmi2Status sig { return fail((Model *)c, fn, "not supported"); }
UNSUPPORTED(fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]), "fmi2GetInteger")
UNSUPPORTED(fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]), "fmi2GetBoolean")
UNSUPPORTED(fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]), "fmi2GetString")
UNSUPPORTED(fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]), "fmi2SetInteger")
UNSUPPORTED(fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]), "fmi2SetBoolean")
UNSUPPORTED(fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]), "fmi2SetString")
UNSUPPORTED(fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s), "fmi2GetFMUstate")
UNSUPPORTED(fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s), "fmi2SetFMUstate")
UNSUPPORTED(fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s), "fmi2FreeFMUstate")
UNSUPPORTED(fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *n), "fmi2SerializedFMUstateSize")
UNSUPPORTED(fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n), "fmi2SerializeFMUstate")
UNSUPPORTED(fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *s), "fmi2DeSerializeFMUstate")
UNSUPPORTED(fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference a[], size_t na, const fmi2ValueReference b[], size_t nb, const fmi2Real dv[], fmi2Real r[]), "fmi2GetDirectionalDerivative")
UNSUPPORTED(fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer o[], fmi2Real v[]), "fmi2GetRealOutputDerivatives")
UNSUPPORTED(fmi2CancelStep(fmi2Component c), "fmi2CancelStep")
UNSUPPORTED(fmi2GetStatus(fmi2Component c, const fmi2StatusKind k, fmi2Status *v), "fmi2GetStatus")
UNSUPPORTED(fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind k, fmi2Real *v), "fmi2GetRealStatus")
UNSUPPORTED(fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind k, fmi2Integer *v), "fmi2GetIntegerStatus")
UNSUPPORTED(fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind k, fmi2Boolean *v), "fmi2GetBooleanStatus")
UNSUPPORTED(fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind k, fmi2String *v), "fmi2GetStringStatus")

FMI2_Export fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer order[], const fmi2Real v[]) {
    Model *m = c;
    for (size_t i = 0; i < n; i++) {
        if (vr[i] != 0 || order[i] != 1) return fail(m, "fmi2SetRealInputDerivatives", "only du/dt of u (vr 0, order 1)");
        m->u = input_at(m, m->t); m->t_u = m->t; m->du = v[i];
    }
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior) {
    Model *m = c;
    if (fabs(t - m->t) > 1e-9 * (1.0 + fabs(t))) return fail(m, "fmi2DoStep", "currentCommunicationPoint is not the FMU's time");
    if (!(h > 0)) return fail(m, "fmi2DoStep", "step size must be > 0");
    int n = (int)ceil(h / 1e-3 - 1e-9); if (n < 1) n = 1;
    double dt = h / n, k1[2], k2[2], k3[2], k4[2], xs[2];
    for (int s = 0; s < n; s++) {
        double ts = t + s * dt;
        deriv(m, m->x, input_at(m, ts), k1);
        for (int j = 0; j < 2; j++) xs[j] = m->x[j] + 0.5 * dt * k1[j];
        deriv(m, xs, input_at(m, ts + 0.5 * dt), k2);
        for (int j = 0; j < 2; j++) xs[j] = m->x[j] + 0.5 * dt * k2[j];
        deriv(m, xs, input_at(m, ts + 0.5 * dt), k3);
        for (int j = 0; j < 2; j++) xs[j] = m->x[j] + dt * k3[j];
        deriv(m, xs, input_at(m, ts + dt), k4);
        for (int j = 0; j < 2; j++) m->x[j] += dt / 6.0 * (k1[j] + 2 * k2[j] + 2 * k3[j] + k4[j]);
    }
    m->t = t + h;
    return fmi2OK;
}

/* Model Exchange */
FMI2_Export fmi2Status fmi2EnterEventMode(fmi2Component c) { return fmi2OK; }
FMI2_Export fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *e) {
    memset(e, 0, sizeof *e); return fmi2OK;
}
FMI2_Export fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) { return fmi2OK; }
FMI2_Export fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean np, fmi2Boolean *ev, fmi2Boolean *term) {
    *ev = fmi2False; *term = fmi2False; return fmi2OK;
}
FMI2_Export fmi2Status fmi2SetTime(fmi2Component c, fmi2Real t) { ((Model *)c)->t = t; ((Model *)c)->t_u = t; return fmi2OK; }
FMI2_Export fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t n) {
    Model *m = c;
    if (n != 2) return fail(m, "fmi2SetContinuousStates", "nx must be 2");
    if (!isfinite(x[0]) || !isfinite(x[1])) return fail(m, "fmi2SetContinuousStates", "state is not finite");
    m->x[0] = x[0]; m->x[1] = x[1]; return fmi2OK;
}
FMI2_Export fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real dx[], size_t n) {
    Model *m = c;
    if (n != 2) return fail(m, "fmi2GetDerivatives", "nx must be 2");
    deriv(m, m->x, input_at(m, m->t), dx); return fmi2OK;
}
FMI2_Export fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real z[], size_t n) { return fmi2OK; }
FMI2_Export fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t n) {
    Model *m = c;
    if (n != 2) return fail(m, "fmi2GetContinuousStates", "nx must be 2");
    x[0] = m->x[0]; x[1] = m->x[1]; return fmi2OK;
}
FMI2_Export fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x[], size_t n) {
    for (size_t i = 0; i < n; i++) x[i] = 1.0;
    return fmi2OK;
}
