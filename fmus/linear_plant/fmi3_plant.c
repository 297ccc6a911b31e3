/* FMI 3.0 API of the linear plant: one binary for Co-Simulation and Model Exchange.
 *
 * FMI 3.0 Co-Simulation has no input derivatives, so the input is held constant over each
 * communication step and doStep is the exact zero-order-hold step x+ = e^{Ah} x + G0 u.
 * All variables are scalars with the same names and value references as in FMI 2.0 (plant.h);
 * "time" (vr 0) is the independent variable. No events, clocks, structural parameters or
 * Scheduled Execution: those functions report an error. Errors are always logged; with debug
 * logging on, recomputation of the step matrices is logged under logCache.
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"
#include "plant.h"

typedef enum { PH_INSTANTIATED, PH_INIT, PH_EVENT, PH_STEP, PH_CONTINUOUS, PH_TERMINATED } Phase;
typedef enum { TYPE_ME, TYPE_CS } InstanceType;

typedef struct {
    Plant p;
    InstanceType type;
    Phase phase;
    fmi3Boolean logging, eventModeUsed;
    char name[128];
    fmi3InstanceEnvironment env;
    fmi3LogMessageCallback logger;
} Instance;

#define STATE_MAGIC 0x4c503353u /* "LP3S": serialized FMU state, followed by NX and a Plant */

static void log_msg(const Instance *c, fmi3Status status, const char *category, const char *fmt, ...) {
    char msg[512];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    if (c->logger) c->logger(c->env, status, category, msg);
}

#define FAIL(c, fn, ...) (log_msg((c), fmi3Error, "logStatusError", fn ": " __VA_ARGS__), fmi3Error)

static int bad_call(const Instance *c, const char *fn, int type_mask, unsigned phase_mask) {
    if (!((1 << c->type) & type_mask)) {
        log_msg(c, fmi3Error, "logStatusError", "%s: not available for a %s instance", fn,
                c->type == TYPE_CS ? "Co-Simulation" : "Model Exchange");
        return 1;
    }
    if (!((1u << c->phase) & phase_mask)) {
        static const char *names[] = {"instantiated", "initialization mode", "event mode",
                                      "step mode", "continuous-time mode", "terminated"};
        log_msg(c, fmi3Error, "logStatusError", "%s: not allowed in %s", fn, names[c->phase]);
        return 1;
    }
    return 0;
}

#define ANY_TYPE ((1 << TYPE_ME) | (1 << TYPE_CS))
#define ME_ONLY (1 << TYPE_ME)
#define CS_ONLY (1 << TYPE_CS)
#define P(ph) (1u << (ph))
#define RUNNING (P(PH_EVENT) | P(PH_STEP) | P(PH_CONTINUOUS))
#define VALUES (P(PH_INIT) | RUNNING | P(PH_TERMINATED))
#define ALIVE (P(PH_INSTANTIATED) | VALUES)

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[]) {
    (void)nCategories;
    (void)categories;
    ((Instance *)instance)->logging = loggingOn;
    return fmi3OK;
}

static Instance *instantiate(InstanceType type, fmi3String instanceName, fmi3String token, fmi3Boolean loggingOn,
                             fmi3InstanceEnvironment env, fmi3LogMessageCallback logger) {
    Instance *c = calloc(1, sizeof *c);
    if (!c) return NULL;
    c->type = type;
    c->logging = loggingOn;
    c->env = env;
    c->logger = logger;
    snprintf(c->name, sizeof c->name, "%s", instanceName ? instanceName : "LinearPlant3");
    if (!token || strcmp(token, PLANT_GUID) != 0) {
        log_msg(c, fmi3Error, "logStatusError",
                "fmi3Instantiate: instantiationToken %s does not match this binary (%s): rebuild the FMU",
                token ? token : "(null)", PLANT_GUID);
        free(c);
        return NULL;
    }
    plant_defaults(&c->p);
    return c;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage) {
    (void)resourcePath;
    (void)visible;
    return instantiate(TYPE_ME, instanceName, instantiationToken, loggingOn, instanceEnvironment, logMessage);
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                         fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                         fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate) {
    (void)resourcePath; (void)visible; (void)earlyReturnAllowed; (void)requiredIntermediateVariables;
    (void)nRequiredIntermediateVariables; (void)intermediateUpdate;
    Instance *c = instantiate(TYPE_CS, instanceName, instantiationToken, loggingOn, instanceEnvironment, logMessage);
    if (c) c->eventModeUsed = eventModeUsed;
    return c;
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String instantiationToken,
                                               fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                               fmi3InstanceEnvironment instanceEnvironment,
                                               fmi3LogMessageCallback logMessage, fmi3ClockUpdateCallback clockUpdate,
                                               fmi3LockPreemptionCallback lockPreemption,
                                               fmi3UnlockPreemptionCallback unlockPreemption) {
    (void)instanceName; (void)instantiationToken; (void)resourcePath; (void)visible; (void)loggingOn;
    (void)clockUpdate; (void)lockPreemption; (void)unlockPreemption;
    if (logMessage)
        logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                   "fmi3InstantiateScheduledExecution: Scheduled Execution is not supported");
    return NULL;
}

void fmi3FreeInstance(fmi3Instance instance) { free(instance); }

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                       fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    Instance *c = instance;
    (void)toleranceDefined; (void)tolerance; (void)stopTimeDefined; (void)stopTime;
    if (bad_call(c, "fmi3EnterInitializationMode", ANY_TYPE, P(PH_INSTANTIATED))) return fmi3Error;
    if (!isfinite(startTime)) return FAIL(c, "fmi3EnterInitializationMode", "startTime %g is not finite", startTime);
    c->p.t = c->p.t_base = startTime;
    c->phase = PH_INIT;
    return fmi3OK;
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
    Instance *c = instance;
    if (bad_call(c, "fmi3ExitInitializationMode", ANY_TYPE, P(PH_INIT))) return fmi3Error;
    c->phase = (c->type == TYPE_CS && !c->eventModeUsed) ? PH_STEP : PH_EVENT;
    return fmi3OK;
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance) {
    Instance *c = instance;
    if (bad_call(c, "fmi3EnterEventMode", ANY_TYPE, P(PH_STEP) | P(PH_CONTINUOUS))) return fmi3Error;
    c->phase = PH_EVENT;
    return fmi3OK;
}

fmi3Status fmi3Terminate(fmi3Instance instance) {
    Instance *c = instance;
    if (bad_call(c, "fmi3Terminate", ANY_TYPE, RUNNING)) return fmi3Error;
    c->phase = PH_TERMINATED;
    return fmi3OK;
}

fmi3Status fmi3Reset(fmi3Instance instance) {
    Instance *c = instance;
    plant_defaults(&c->p);
    c->phase = PH_INSTANTIATED;
    return fmi3OK;
}

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                          fmi3Float64 values[], size_t nValues) {
    Instance *c = instance;
    if (bad_call(c, "fmi3GetFloat64", ANY_TYPE, ALIVE)) return fmi3Error;
    if (nValues != nValueReferences)
        return FAIL(c, "fmi3GetFloat64", "nValues = %zu but all variables are scalars (nValueReferences = %zu)",
                    nValues, nValueReferences);
    for (size_t i = 0; i < nValueReferences; i++) {
        if (plant_kind(valueReferences[i]) == KIND_UNKNOWN)
            return FAIL(c, "fmi3GetFloat64", "unknown value reference %u", valueReferences[i]);
        values[i] = plant_get(&c->p, valueReferences[i]);
    }
    return fmi3OK;
}

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                          const fmi3Float64 values[], size_t nValues) {
    Instance *c = instance;
    char err[256];
    if (bad_call(c, "fmi3SetFloat64", ANY_TYPE, P(PH_INSTANTIATED) | P(PH_INIT) | RUNNING)) return fmi3Error;
    if (nValues != nValueReferences)
        return FAIL(c, "fmi3SetFloat64", "nValues = %zu but all variables are scalars (nValueReferences = %zu)",
                    nValues, nValueReferences);
    const int fixed = c->phase != PH_INSTANTIATED && c->phase != PH_INIT;
    for (size_t i = 0; i < nValueReferences; i++)
        if (plant_try_set(&c->p, valueReferences[i], values[i], fixed, err, sizeof err))
            return FAIL(c, "fmi3SetFloat64", "%s", err);
    return fmi3OK;
}

/* All variables are Float64: every other type has no value references. */
#define NO_VARIABLES(fn, T)                                                                                  \
    fmi3Status fn(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, \
                  T values[], size_t nValues) {                                                              \
        (void)values; (void)nValues;                                                                         \
        if (nValueReferences == 0) return fmi3OK;                                                            \
        return FAIL((Instance *)instance, #fn, "unknown value reference %u", valueReferences[0]);            \
    }
NO_VARIABLES(fmi3GetFloat32, fmi3Float32)
NO_VARIABLES(fmi3GetInt8, fmi3Int8)
NO_VARIABLES(fmi3GetUInt8, fmi3UInt8)
NO_VARIABLES(fmi3GetInt16, fmi3Int16)
NO_VARIABLES(fmi3GetUInt16, fmi3UInt16)
NO_VARIABLES(fmi3GetInt32, fmi3Int32)
NO_VARIABLES(fmi3GetUInt32, fmi3UInt32)
NO_VARIABLES(fmi3GetInt64, fmi3Int64)
NO_VARIABLES(fmi3GetUInt64, fmi3UInt64)
NO_VARIABLES(fmi3GetBoolean, fmi3Boolean)
NO_VARIABLES(fmi3GetString, fmi3String)
NO_VARIABLES(fmi3SetFloat32, const fmi3Float32)
NO_VARIABLES(fmi3SetInt8, const fmi3Int8)
NO_VARIABLES(fmi3SetUInt8, const fmi3UInt8)
NO_VARIABLES(fmi3SetInt16, const fmi3Int16)
NO_VARIABLES(fmi3SetUInt16, const fmi3UInt16)
NO_VARIABLES(fmi3SetInt32, const fmi3Int32)
NO_VARIABLES(fmi3SetUInt32, const fmi3UInt32)
NO_VARIABLES(fmi3SetInt64, const fmi3Int64)
NO_VARIABLES(fmi3SetUInt64, const fmi3UInt64)
NO_VARIABLES(fmi3SetBoolean, const fmi3Boolean)
NO_VARIABLES(fmi3SetString, const fmi3String)

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                         size_t valueSizes[], fmi3Binary values[], size_t nValues) {
    (void)valueSizes; (void)values; (void)nValues;
    if (nValueReferences == 0) return fmi3OK;
    return FAIL((Instance *)instance, "fmi3GetBinary", "unknown value reference %u", valueReferences[0]);
}

fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                         const size_t valueSizes[], const fmi3Binary values[], size_t nValues) {
    (void)valueSizes; (void)values; (void)nValues;
    if (nValueReferences == 0) return fmi3OK;
    return FAIL((Instance *)instance, "fmi3SetBinary", "unknown value reference %u", valueReferences[0]);
}

/* Features this FMU does not have: clocks, configuration mode, dependency queries, adjoints. */
#define UNSUPPORTED(fn, what, ...)                                         \
    fmi3Status fn(fmi3Instance instance, __VA_ARGS__) {                    \
        return FAIL((Instance *)instance, #fn, what " is not supported"); \
    }
#define UNSUPPORTED0(fn, what)                                             \
    fmi3Status fn(fmi3Instance instance) {                                 \
        return FAIL((Instance *)instance, #fn, what " is not supported"); \
    }
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wunused-parameter"
UNSUPPORTED(fmi3GetClock, "the FMU has no clocks;", const fmi3ValueReference vr[], size_t n, fmi3Clock v[])
UNSUPPORTED(fmi3SetClock, "the FMU has no clocks;", const fmi3ValueReference vr[], size_t n, const fmi3Clock v[])
UNSUPPORTED(fmi3GetIntervalDecimal, "the FMU has no clocks;", const fmi3ValueReference vr[], size_t n, fmi3Float64 i[],
            fmi3IntervalQualifier q[])
UNSUPPORTED(fmi3GetIntervalFraction, "the FMU has no clocks;", const fmi3ValueReference vr[], size_t n,
            fmi3UInt64 c[], fmi3UInt64 r[], fmi3IntervalQualifier q[])
UNSUPPORTED(fmi3GetShiftDecimal, "the FMU has no clocks;", const fmi3ValueReference vr[], size_t n, fmi3Float64 s[])
UNSUPPORTED(fmi3GetShiftFraction, "the FMU has no clocks;", const fmi3ValueReference vr[], size_t n, fmi3UInt64 c[],
            fmi3UInt64 r[])
UNSUPPORTED(fmi3SetIntervalDecimal, "the FMU has no clocks;", const fmi3ValueReference vr[], size_t n,
            const fmi3Float64 i[])
UNSUPPORTED(fmi3SetIntervalFraction, "the FMU has no clocks;", const fmi3ValueReference vr[], size_t n,
            const fmi3UInt64 c[], const fmi3UInt64 r[])
UNSUPPORTED(fmi3SetShiftDecimal, "the FMU has no clocks;", const fmi3ValueReference vr[], size_t n,
            const fmi3Float64 s[])
UNSUPPORTED(fmi3SetShiftFraction, "the FMU has no clocks;", const fmi3ValueReference vr[], size_t n,
            const fmi3UInt64 c[], const fmi3UInt64 r[])
UNSUPPORTED(fmi3ActivateModelPartition, "Scheduled Execution", fmi3ValueReference clockReference, fmi3Float64 t)
UNSUPPORTED(fmi3GetNumberOfVariableDependencies, "querying dependencies (see modelDescription.xml)",
            fmi3ValueReference vr, size_t *n)
UNSUPPORTED(fmi3GetVariableDependencies, "querying dependencies (see modelDescription.xml)", fmi3ValueReference d,
            size_t ed[], fmi3ValueReference in[], size_t ei[], fmi3DependencyKind k[], size_t n)
UNSUPPORTED(fmi3GetAdjointDerivative, "the adjoint derivative", const fmi3ValueReference u[], size_t nu,
            const fmi3ValueReference k[], size_t nk, const fmi3Float64 s[], size_t ns, fmi3Float64 o[], size_t no)
UNSUPPORTED(fmi3GetOutputDerivatives, "output derivatives (no input derivatives in FMI 3.0 either)",
            const fmi3ValueReference vr[], size_t n, const fmi3Int32 orders[], fmi3Float64 v[], size_t nv)
UNSUPPORTED0(fmi3EnterConfigurationMode, "configuration mode (no structural parameters: nx is fixed at build time)")
UNSUPPORTED0(fmi3ExitConfigurationMode, "configuration mode (no structural parameters: nx is fixed at build time)")
#pragma GCC diagnostic pop

/* ---- FMU state: a copy of the Plant (parameters, state, input, step cache) ---- */

fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    Instance *c = instance;
    if (!*FMUState && !(*FMUState = malloc(sizeof(Plant)))) return FAIL(c, "fmi3GetFMUState", "out of memory");
    memcpy(*FMUState, &c->p, sizeof(Plant));
    return fmi3OK;
}

fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState) {
    Instance *c = instance;
    if (!FMUState) return FAIL(c, "fmi3SetFMUState", "FMUState is NULL");
    memcpy(&c->p, FMUState, sizeof(Plant));
    return fmi3OK;
}

fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    (void)instance;
    if (FMUState) {
        free(*FMUState);
        *FMUState = NULL;
    }
    return fmi3OK;
}

#define SERIAL_SIZE (2 * sizeof(unsigned) + sizeof(Plant))

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState, size_t *size) {
    (void)instance; (void)FMUState;
    *size = SERIAL_SIZE;
    return fmi3OK;
}

fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState, fmi3Byte serializedState[], size_t size) {
    Instance *c = instance;
    const unsigned head[2] = {STATE_MAGIC, NX};
    if (size < SERIAL_SIZE) return FAIL(c, "fmi3SerializeFMUState", "buffer of %zu bytes, need %zu", size, SERIAL_SIZE);
    memcpy(serializedState, head, sizeof head);
    memcpy(serializedState + sizeof head, FMUState, sizeof(Plant));
    return fmi3OK;
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[], size_t size,
                                   fmi3FMUState *FMUState) {
    Instance *c = instance;
    unsigned head[2];
    if (size != SERIAL_SIZE) return FAIL(c, "fmi3DeserializeFMUState", "got %zu bytes, expected %zu", size, SERIAL_SIZE);
    memcpy(head, serializedState, sizeof head);
    if (head[0] != STATE_MAGIC || head[1] != NX)
        return FAIL(c, "fmi3DeserializeFMUState", "not a state of this FMU (magic %x, nx %u; expected nx %u)",
                    head[0], head[1], NX);
    if (!*FMUState && !(*FMUState = malloc(sizeof(Plant)))) return FAIL(c, "fmi3DeserializeFMUState", "out of memory");
    memcpy(*FMUState, serializedState + sizeof head, sizeof(Plant));
    return fmi3OK;
}

fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                        const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[],
                                        size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity) {
    Instance *c = instance;
    if (bad_call(c, "fmi3GetDirectionalDerivative", ANY_TYPE, VALUES)) return fmi3Error;
    if (nSeed != nKnowns || nSensitivity != nUnknowns)
        return FAIL(c, "fmi3GetDirectionalDerivative", "all variables are scalars: need nSeed = nKnowns, nSensitivity = nUnknowns");
    for (size_t i = 0; i < nUnknowns; i++) {
        double s = 0.0, J;
        for (size_t j = 0; j < nKnowns; j++) {
            if (plant_partial(&c->p, unknowns[i], knowns[j], &J))
                return FAIL(c, "fmi3GetDirectionalDerivative",
                            "no partial derivative of vr %u with respect to vr %u (unknowns: x, der(x), y; knowns: x, u)",
                            unknowns[i], knowns[j]);
            s += J * seed[j];
        }
        sensitivity[i] = s;
    }
    return fmi3OK;
}

/* ---- events: there are none ---- */

fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance) { (void)instance; return fmi3OK; }

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate,
                                    fmi3Boolean *terminateSimulation, fmi3Boolean *nominalsOfContinuousStatesChanged,
                                    fmi3Boolean *valuesOfContinuousStatesChanged, fmi3Boolean *nextEventTimeDefined,
                                    fmi3Float64 *nextEventTime) {
    Instance *c = instance;
    if (bad_call(c, "fmi3UpdateDiscreteStates", ANY_TYPE, P(PH_EVENT))) return fmi3Error;
    *discreteStatesNeedUpdate = *terminateSimulation = *nominalsOfContinuousStatesChanged = fmi3False;
    *valuesOfContinuousStatesChanged = *nextEventTimeDefined = fmi3False;
    *nextEventTime = 0.0;
    return fmi3OK;
}

/* ---- Model Exchange ---- */

fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance) {
    Instance *c = instance;
    if (bad_call(c, "fmi3EnterContinuousTimeMode", ME_ONLY, P(PH_EVENT))) return fmi3Error;
    c->phase = PH_CONTINUOUS;
    return fmi3OK;
}

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean *enterEventMode, fmi3Boolean *terminateSimulation) {
    Instance *c = instance;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (bad_call(c, "fmi3CompletedIntegratorStep", ME_ONLY, P(PH_CONTINUOUS))) return fmi3Error;
    *enterEventMode = *terminateSimulation = fmi3False;
    return fmi3OK;
}

fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time) {
    Instance *c = instance;
    if (bad_call(c, "fmi3SetTime", ME_ONLY, P(PH_EVENT) | P(PH_CONTINUOUS))) return fmi3Error;
    if (!isfinite(time)) return FAIL(c, "fmi3SetTime", "time %g is not finite", time);
    c->p.t = time;
    return fmi3OK;
}

static fmi3Status check_nx(Instance *c, const char *fn, size_t n) {
    if (n != NX) {
        log_msg(c, fmi3Error, "logStatusError", "%s: nContinuousStates = %zu, but the FMU has %d states", fn, n, NX);
        return fmi3Error;
    }
    return fmi3OK;
}

fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 continuousStates[], size_t n) {
    Instance *c = instance;
    if (bad_call(c, "fmi3SetContinuousStates", ME_ONLY, P(PH_CONTINUOUS)) || check_nx(c, "fmi3SetContinuousStates", n))
        return fmi3Error;
    for (size_t i = 0; i < n; i++)
        if (!isfinite(continuousStates[i]))
            return FAIL(c, "fmi3SetContinuousStates", "x[%zu] = %g is not finite", i + 1, continuousStates[i]);
    memcpy(c->p.x, continuousStates, sizeof c->p.x);
    return fmi3OK;
}

fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 derivatives[], size_t n) {
    Instance *c = instance;
    if (bad_call(c, "fmi3GetContinuousStateDerivatives", ME_ONLY, VALUES) ||
        check_nx(c, "fmi3GetContinuousStateDerivatives", n))
        return fmi3Error;
    plant_derivatives(&c->p, derivatives);
    return fmi3OK;
}

fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 eventIndicators[], size_t n) {
    (void)eventIndicators;
    if (n != 0) return FAIL((Instance *)instance, "fmi3GetEventIndicators", "n = %zu, but the FMU has no event indicators", n);
    return fmi3OK;
}

fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 continuousStates[], size_t n) {
    Instance *c = instance;
    if (bad_call(c, "fmi3GetContinuousStates", ME_ONLY, VALUES) || check_nx(c, "fmi3GetContinuousStates", n))
        return fmi3Error;
    memcpy(continuousStates, c->p.x, sizeof c->p.x);
    return fmi3OK;
}

fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[], size_t n) {
    if (check_nx(instance, "fmi3GetNominalsOfContinuousStates", n)) return fmi3Error;
    for (size_t i = 0; i < n; i++) nominals[i] = 1.0;
    return fmi3OK;
}

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *nEventIndicators) {
    (void)instance;
    *nEventIndicators = 0;
    return fmi3OK;
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *nContinuousStates) {
    (void)instance;
    *nContinuousStates = NX;
    return fmi3OK;
}

/* ---- Co-Simulation ---- */

fmi3Status fmi3EnterStepMode(fmi3Instance instance) {
    Instance *c = instance;
    if (bad_call(c, "fmi3EnterStepMode", CS_ONLY, P(PH_EVENT))) return fmi3Error;
    c->phase = PH_STEP;
    return fmi3OK;
}

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint, fmi3Float64 communicationStepSize,
                      fmi3Boolean noSetFMUStatePriorToCurrentPoint, fmi3Boolean *eventHandlingNeeded,
                      fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime) {
    Instance *c = instance;
    const double tc = currentCommunicationPoint, h = communicationStepSize;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (bad_call(c, "fmi3DoStep", CS_ONLY, P(PH_STEP))) return fmi3Error;
    if (!isfinite(tc) || !isfinite(h) || h < 0.0)
        return FAIL(c, "fmi3DoStep", "need finite currentCommunicationPoint and step size >= 0, got %g and %g", tc, h);
    if (fabs(tc - c->p.t) > 1e-9 * fmax(1.0, fabs(tc)))
        return FAIL(c, "fmi3DoStep", "currentCommunicationPoint %.17g differs from the FMU time %.17g", tc, c->p.t);
    /* adopt the master's clock so that rounding in its time arithmetic does not accumulate here */
    c->p.t_base += tc - c->p.t;
    c->p.t = tc;
    if (c->logging && (!c->p.cache_valid || c->p.h_cached != h))
        log_msg(c, fmi3OK, "logCache", "fmi3DoStep: computing expm of the augmented matrix for h = %.17g", h);
    plant_step(&c->p, h);
    *eventHandlingNeeded = *terminateSimulation = *earlyReturn = fmi3False;
    *lastSuccessfulTime = c->p.t;
    return fmi3OK;
}
