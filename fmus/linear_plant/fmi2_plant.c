/* FMI 2.0 API of the linear plant: one binary for Co-Simulation and Model Exchange.
 *
 * Co-Simulation steps exactly (plant_step) with the input held, or ramped when the master
 * sets an order-1 input derivative with fmi2SetRealInputDerivatives. The standard says
 * inputs and their derivatives "are set with respect to the beginning of a communication
 * time step" and says nothing about resetting them, so the derivative is treated like any
 * other input value: it stays in effect until it is set again. Setting u or udot restarts
 * the ramp at the current time: u(t) = u_set + udot (t - t_set).
 *
 * Errors and warnings always go to the logger (category logStatusError / logStatusWarning);
 * with debug logging on, recomputation of the step matrices is logged under logCache.
 * An error leaves the instance usable: the offending call has no effect.
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "plant.h"

typedef enum { PH_INSTANTIATED, PH_INIT, PH_STEP, PH_EVENT, PH_CONTINUOUS, PH_TERMINATED } Phase;

typedef struct {
    Plant p;
    fmi2Type type;
    Phase phase;
    fmi2Boolean logging;
    char name[128];
    fmi2CallbackFunctions cb;
} Instance;

#define STATE_MAGIC 0x4c503253u /* "LP2S": serialized FMU state, followed by NX and a Plant */

static void log_msg(const Instance *c, fmi2Status status, const char *category, const char *fmt, ...) {
    char msg[512], esc[1024];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    /* the logger treats the message as a printf format */
    size_t k = 0;
    for (const char *s = msg; *s && k + 2 < sizeof esc; s++) {
        if (*s == '%') esc[k++] = '%';
        esc[k++] = *s;
    }
    esc[k] = '\0';
    if (c->cb.logger) c->cb.logger(c->cb.componentEnvironment, c->name, status, category, esc);
}

#define FAIL(c, fn, ...) (log_msg((c), fmi2Error, "logStatusError", fn ": " __VA_ARGS__), fmi2Error)

/* Returns nonzero (and logs) unless the instance is of the given type and in one of the phases. */
static int bad_call(const Instance *c, const char *fn, int type_mask, unsigned phase_mask) {
    if (!((1 << c->type) & type_mask)) {
        log_msg(c, fmi2Error, "logStatusError", "%s: not available for a %s instance", fn,
                c->type == fmi2CoSimulation ? "Co-Simulation" : "Model Exchange");
        return 1;
    }
    if (!((1u << c->phase) & phase_mask)) {
        static const char *names[] = {"instantiated", "initialization mode", "step mode",
                                      "event mode", "continuous-time mode", "terminated"};
        log_msg(c, fmi2Error, "logStatusError", "%s: not allowed in %s", fn, names[c->phase]);
        return 1;
    }
    return 0;
}

#define ANY_TYPE ((1 << fmi2ModelExchange) | (1 << fmi2CoSimulation))
#define ME_ONLY (1 << fmi2ModelExchange)
#define CS_ONLY (1 << fmi2CoSimulation)
#define P(ph) (1u << (ph))
#define RUNNING (P(PH_STEP) | P(PH_EVENT) | P(PH_CONTINUOUS))
#define ALIVE (P(PH_INSTANTIATED) | P(PH_INIT) | RUNNING | P(PH_TERMINATED))
#define VALUES (P(PH_INIT) | RUNNING | P(PH_TERMINATED))

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component comp, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    (void)nCategories;
    (void)categories;
    ((Instance *)comp)->logging = loggingOn;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    (void)fmuResourceLocation;
    (void)visible;
    if (!functions) return NULL;
    Instance *c = functions->allocateMemory ? functions->allocateMemory(1, sizeof *c) : calloc(1, sizeof *c);
    if (!c) return NULL;
    memset(c, 0, sizeof *c);
    c->cb = *functions;
    c->type = fmuType;
    c->logging = loggingOn;
    snprintf(c->name, sizeof c->name, "%s", instanceName ? instanceName : "LinearPlant");
    if (!fmuGUID || strcmp(fmuGUID, PLANT_GUID) != 0) {
        log_msg(c, fmi2Error, "logStatusError",
                "fmi2Instantiate: GUID %s does not match this binary (%s): rebuild the FMU",
                fmuGUID ? fmuGUID : "(null)", PLANT_GUID);
        if (functions->freeMemory) functions->freeMemory(c); else free(c);
        return NULL;
    }
    plant_defaults(&c->p);
    return c;
}

void fmi2FreeInstance(fmi2Component comp) {
    Instance *c = comp;
    if (!c) return;
    if (c->cb.freeMemory) c->cb.freeMemory(c); else free(c);
}

fmi2Status fmi2SetupExperiment(fmi2Component comp, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    Instance *c = comp;
    (void)toleranceDefined; (void)tolerance; (void)stopTimeDefined; (void)stopTime;
    if (bad_call(c, "fmi2SetupExperiment", ANY_TYPE, P(PH_INSTANTIATED))) return fmi2Error;
    if (!isfinite(startTime)) return FAIL(c, "fmi2SetupExperiment", "startTime %g is not finite", startTime);
    c->p.t = c->p.t_base = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component comp) {
    Instance *c = comp;
    if (bad_call(c, "fmi2EnterInitializationMode", ANY_TYPE, P(PH_INSTANTIATED))) return fmi2Error;
    c->phase = PH_INIT;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component comp) {
    Instance *c = comp;
    if (bad_call(c, "fmi2ExitInitializationMode", ANY_TYPE, P(PH_INIT))) return fmi2Error;
    c->phase = c->type == fmi2CoSimulation ? PH_STEP : PH_EVENT;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component comp) {
    Instance *c = comp;
    if (bad_call(c, "fmi2Terminate", ANY_TYPE, RUNNING)) return fmi2Error;
    c->phase = PH_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component comp) {
    Instance *c = comp;
    plant_defaults(&c->p);
    c->phase = PH_INSTANTIATED;
    return fmi2OK;
}

fmi2Status fmi2GetReal(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    Instance *c = comp;
    if (bad_call(c, "fmi2GetReal", ANY_TYPE, ALIVE)) return fmi2Error;
    for (size_t i = 0; i < nvr; i++) {
        if (plant_kind(vr[i]) == KIND_UNKNOWN) return FAIL(c, "fmi2GetReal", "unknown value reference %u", vr[i]);
        value[i] = plant_get(&c->p, vr[i]);
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    Instance *c = comp;
    char err[256];
    if (bad_call(c, "fmi2SetReal", ANY_TYPE, P(PH_INSTANTIATED) | P(PH_INIT) | RUNNING)) return fmi2Error;
    const int fixed = c->phase != PH_INSTANTIATED && c->phase != PH_INIT;
    for (size_t i = 0; i < nvr; i++)
        if (plant_try_set(&c->p, vr[i], value[i], fixed, err, sizeof err)) return FAIL(c, "fmi2SetReal", "%s", err);
    return fmi2OK;
}

/* There are no Integer, Boolean or String variables. */
#define NO_VARIABLES(fn, T)                                                                  \
    fmi2Status fn(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, T value[]) { \
        (void)value;                                                                         \
        if (nvr == 0) return fmi2OK;                                                         \
        return FAIL((Instance *)comp, #fn, "unknown value reference %u", vr[0]);             \
    }
NO_VARIABLES(fmi2GetInteger, fmi2Integer)
NO_VARIABLES(fmi2GetBoolean, fmi2Boolean)
NO_VARIABLES(fmi2GetString, fmi2String)
NO_VARIABLES(fmi2SetInteger, const fmi2Integer)
NO_VARIABLES(fmi2SetBoolean, const fmi2Boolean)
NO_VARIABLES(fmi2SetString, const fmi2String)

/* ---- FMU state: a copy of the Plant (parameters, state, input ramp, step cache) ---- */

fmi2Status fmi2GetFMUstate(fmi2Component comp, fmi2FMUstate *FMUstate) {
    Instance *c = comp;
    if (!*FMUstate) {
        *FMUstate = c->cb.allocateMemory ? c->cb.allocateMemory(1, sizeof(Plant)) : calloc(1, sizeof(Plant));
        if (!*FMUstate) return FAIL(c, "fmi2GetFMUstate", "out of memory");
    }
    memcpy(*FMUstate, &c->p, sizeof(Plant));
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component comp, fmi2FMUstate FMUstate) {
    Instance *c = comp;
    if (!FMUstate) return FAIL(c, "fmi2SetFMUstate", "FMUstate is NULL");
    memcpy(&c->p, FMUstate, sizeof(Plant));
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component comp, fmi2FMUstate *FMUstate) {
    Instance *c = comp;
    if (FMUstate && *FMUstate) {
        if (c->cb.freeMemory) c->cb.freeMemory(*FMUstate); else free(*FMUstate);
        *FMUstate = NULL;
    }
    return fmi2OK;
}

#define SERIAL_SIZE (2 * sizeof(unsigned) + sizeof(Plant))

fmi2Status fmi2SerializedFMUstateSize(fmi2Component comp, fmi2FMUstate FMUstate, size_t *size) {
    (void)comp; (void)FMUstate;
    *size = SERIAL_SIZE;
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component comp, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size) {
    Instance *c = comp;
    const unsigned head[2] = {STATE_MAGIC, NX};
    if (size < SERIAL_SIZE) return FAIL(c, "fmi2SerializeFMUstate", "buffer of %zu bytes, need %zu", size, SERIAL_SIZE);
    memcpy(serializedState, head, sizeof head);
    memcpy(serializedState + sizeof head, FMUstate, sizeof(Plant));
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component comp, const fmi2Byte serializedState[], size_t size, fmi2FMUstate *FMUstate) {
    Instance *c = comp;
    unsigned head[2];
    if (size != SERIAL_SIZE) return FAIL(c, "fmi2DeSerializeFMUstate", "got %zu bytes, expected %zu", size, SERIAL_SIZE);
    memcpy(head, serializedState, sizeof head);
    if (head[0] != STATE_MAGIC || head[1] != NX)
        return FAIL(c, "fmi2DeSerializeFMUstate", "not a state of this FMU (magic %x, nx %u; expected nx %u)", head[0], head[1], NX);
    if (!*FMUstate) {
        *FMUstate = c->cb.allocateMemory ? c->cb.allocateMemory(1, sizeof(Plant)) : calloc(1, sizeof(Plant));
        if (!*FMUstate) return FAIL(c, "fmi2DeSerializeFMUstate", "out of memory");
    }
    memcpy(*FMUstate, serializedState + sizeof head, sizeof(Plant));
    return fmi2OK;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component comp, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[]) {
    Instance *c = comp;
    if (bad_call(c, "fmi2GetDirectionalDerivative", ANY_TYPE, VALUES)) return fmi2Error;
    for (size_t i = 0; i < nUnknown; i++) {
        double s = 0.0, J;
        for (size_t j = 0; j < nKnown; j++) {
            if (plant_partial(&c->p, vUnknown_ref[i], vKnown_ref[j], &J))
                return FAIL(c, "fmi2GetDirectionalDerivative",
                            "no partial derivative of vr %u with respect to vr %u (unknowns: x, der(x), y; knowns: x, u)",
                            vUnknown_ref[i], vKnown_ref[j]);
            s += J * dvKnown[j];
        }
        dvUnknown[i] = s;
    }
    return fmi2OK;
}

/* ---- Model Exchange ---- */

fmi2Status fmi2EnterEventMode(fmi2Component comp) {
    Instance *c = comp;
    if (bad_call(c, "fmi2EnterEventMode", ME_ONLY, P(PH_EVENT) | P(PH_CONTINUOUS))) return fmi2Error;
    c->phase = PH_EVENT;
    return fmi2OK;
}

fmi2Status fmi2NewDiscreteStates(fmi2Component comp, fmi2EventInfo *eventInfo) {
    Instance *c = comp;
    if (bad_call(c, "fmi2NewDiscreteStates", ME_ONLY, P(PH_EVENT))) return fmi2Error;
    memset(eventInfo, 0, sizeof *eventInfo); /* no events, no discrete states */
    return fmi2OK;
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component comp) {
    Instance *c = comp;
    if (bad_call(c, "fmi2EnterContinuousTimeMode", ME_ONLY, P(PH_EVENT))) return fmi2Error;
    c->phase = PH_CONTINUOUS;
    return fmi2OK;
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component comp, fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode, fmi2Boolean *terminateSimulation) {
    Instance *c = comp;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (bad_call(c, "fmi2CompletedIntegratorStep", ME_ONLY, P(PH_CONTINUOUS))) return fmi2Error;
    *enterEventMode = fmi2False;
    *terminateSimulation = fmi2False;
    return fmi2OK;
}

fmi2Status fmi2SetTime(fmi2Component comp, fmi2Real time) {
    Instance *c = comp;
    if (bad_call(c, "fmi2SetTime", ME_ONLY, P(PH_EVENT) | P(PH_CONTINUOUS))) return fmi2Error;
    if (!isfinite(time)) return FAIL(c, "fmi2SetTime", "time %g is not finite", time);
    c->p.t = time;
    return fmi2OK;
}

static fmi2Status check_nx(Instance *c, const char *fn, size_t n) {
    if (n != NX) {
        log_msg(c, fmi2Error, "logStatusError", "%s: nx = %zu, but the FMU has %d states", fn, n, NX);
        return fmi2Error;
    }
    return fmi2OK;
}

fmi2Status fmi2SetContinuousStates(fmi2Component comp, const fmi2Real x[], size_t nx) {
    Instance *c = comp;
    if (bad_call(c, "fmi2SetContinuousStates", ME_ONLY, P(PH_CONTINUOUS)) || check_nx(c, "fmi2SetContinuousStates", nx))
        return fmi2Error;
    for (size_t i = 0; i < nx; i++)
        if (!isfinite(x[i])) return FAIL(c, "fmi2SetContinuousStates", "x[%zu] = %g is not finite", i + 1, x[i]);
    memcpy(c->p.x, x, sizeof c->p.x);
    return fmi2OK;
}

fmi2Status fmi2GetDerivatives(fmi2Component comp, fmi2Real derivatives[], size_t nx) {
    Instance *c = comp;
    if (bad_call(c, "fmi2GetDerivatives", ME_ONLY, VALUES) || check_nx(c, "fmi2GetDerivatives", nx)) return fmi2Error;
    plant_derivatives(&c->p, derivatives);
    return fmi2OK;
}

fmi2Status fmi2GetEventIndicators(fmi2Component comp, fmi2Real eventIndicators[], size_t ni) {
    Instance *c = comp;
    (void)eventIndicators;
    if (ni != 0) return FAIL(c, "fmi2GetEventIndicators", "ni = %zu, but the FMU has no event indicators", ni);
    return fmi2OK;
}

fmi2Status fmi2GetContinuousStates(fmi2Component comp, fmi2Real x[], size_t nx) {
    Instance *c = comp;
    if (bad_call(c, "fmi2GetContinuousStates", ME_ONLY, VALUES) || check_nx(c, "fmi2GetContinuousStates", nx)) return fmi2Error;
    memcpy(x, c->p.x, sizeof c->p.x);
    return fmi2OK;
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component comp, fmi2Real x_nominal[], size_t nx) {
    Instance *c = comp;
    if (check_nx(c, "fmi2GetNominalsOfContinuousStates", nx)) return fmi2Error;
    for (size_t i = 0; i < nx; i++) x_nominal[i] = 1.0;
    return fmi2OK;
}

/* ---- Co-Simulation ---- */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    Instance *c = comp;
    if (bad_call(c, "fmi2SetRealInputDerivatives", CS_ONLY, P(PH_INIT) | P(PH_STEP))) return fmi2Error;
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] != VR_U) return FAIL(c, "fmi2SetRealInputDerivatives", "vr %u is not the input u (vr %d)", vr[i], VR_U);
        if (order[i] != 1) return FAIL(c, "fmi2SetRealInputDerivatives", "order %d not supported (only 1)", order[i]);
        if (!isfinite(value[i])) return FAIL(c, "fmi2SetRealInputDerivatives", "der(u) = %g is not finite", value[i]);
        plant_set_input_derivative(&c->p, value[i]);
    }
    return fmi2OK;
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    Instance *c = comp;
    if (bad_call(c, "fmi2GetRealOutputDerivatives", CS_ONLY, VALUES)) return fmi2Error;
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] != VR_Y) return FAIL(c, "fmi2GetRealOutputDerivatives", "vr %u is not the output y (vr %d)", vr[i], VR_Y);
        if (order[i] != 1) return FAIL(c, "fmi2GetRealOutputDerivatives", "order %d not supported (only 1)", order[i]);
        value[i] = plant_output_derivative(&c->p);
    }
    return fmi2OK;
}

fmi2Status fmi2DoStep(fmi2Component comp, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    Instance *c = comp;
    const double tc = currentCommunicationPoint, h = communicationStepSize;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (bad_call(c, "fmi2DoStep", CS_ONLY, P(PH_STEP))) return fmi2Error;
    if (!isfinite(tc) || !isfinite(h) || h < 0.0)
        return FAIL(c, "fmi2DoStep", "need finite currentCommunicationPoint and step size >= 0, got %g and %g", tc, h);
    if (fabs(tc - c->p.t) > 1e-9 * fmax(1.0, fabs(tc)))
        return FAIL(c, "fmi2DoStep", "currentCommunicationPoint %.17g differs from the FMU time %.17g", tc, c->p.t);
    /* adopt the master's clock so that rounding in its time arithmetic does not accumulate here */
    c->p.t_base += tc - c->p.t;
    c->p.t = tc;
    if (c->logging && (!c->p.cache_valid || c->p.h_cached != h))
        log_msg(c, fmi2OK, "logCache", "fmi2DoStep: computing expm of the augmented matrix for h = %.17g", h);
    plant_step(&c->p, h);
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component comp) {
    return FAIL((Instance *)comp, "fmi2CancelStep", "doStep always completes synchronously; nothing to cancel");
}

fmi2Status fmi2GetStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Status *value) {
    (void)s;
    (void)comp;
    *value = fmi2OK; /* steps never pend */
    return fmi2OK;
}

fmi2Status fmi2GetRealStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Real *value) {
    Instance *c = comp;
    if (s != fmi2LastSuccessfulTime) return FAIL(c, "fmi2GetRealStatus", "status kind %d has no real value", (int)s);
    *value = c->p.t;
    return fmi2OK;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Integer *value) {
    (void)value;
    return FAIL((Instance *)comp, "fmi2GetIntegerStatus", "status kind %d has no integer value", (int)s);
}

fmi2Status fmi2GetBooleanStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Boolean *value) {
    Instance *c = comp;
    if (s != fmi2Terminated) return FAIL(c, "fmi2GetBooleanStatus", "status kind %d has no boolean value", (int)s);
    *value = fmi2False;
    return fmi2OK;
}

fmi2Status fmi2GetStringStatus(fmi2Component comp, const fmi2StatusKind s, fmi2String *value) {
    (void)value;
    return FAIL((Instance *)comp, "fmi2GetStringStatus", "status kind %d has no string value", (int)s);
}
