/* The FMI 3.0 co-simulation API over a pythonfmu3 (Fmi3Slave) slave object: slave.c does
 * the work; this file maps FMI 3.0's functions, types and logger onto it. Step Mode only
 * (no event mode, no early return, no clocks): what the modelDescription declares. */
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"
#include "slave.h"

static const SlaveNames FMI3 = {
    3, "Fmi3Slave", "fmi3", 0,
    {[M_SETUP] = "setup_experiment", [M_ENTER_INIT] = "enter_initialization_mode",
     [M_EXIT_INIT] = "exit_initialization_mode", [M_DO_STEP] = "do_step", [M_TERMINATE] = "terminate",
     [M_GET_REAL] = "get_float64", [M_GET_INT] = "get_int32", [M_GET_INT64] = "get_int64",
     [M_GET_BOOL] = "get_boolean", [M_GET_STRING] = "get_string", [M_SET_REAL] = "set_float64",
     [M_SET_INT] = "set_int32", [M_SET_INT64] = "set_int64", [M_SET_BOOL] = "set_boolean",
     [M_SET_STRING] = "set_string", [M_GET_STATE] = "_get_fmu_state", [M_SET_STATE] = "_set_fmu_state",
     [M_TO_BYTES] = "_fmu_state_to_bytes", [M_FROM_BYTES] = "_fmu_state_from_bytes"}};

typedef struct {
    fmi3InstanceEnvironment environment;
    fmi3LogMessageCallback log;
    Slave *slave;
} Instance;

#define SLAVE(i) (((Instance *)(i))->slave)
#define CHECK(i)                     \
    do {                             \
        if (!(i)) return fmi3Error;  \
    } while (0)

static void emit(void *host, const char *instance, int status, const char *category, const char *text) {
    const Instance *i = host;
    (void)instance;
    if (i->log) i->log(i->environment, (fmi3Status)status, category, text);
}

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                         fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                         fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate) {
    Instance *i = calloc(1, sizeof *i);
    if (!i) return NULL;
    i->environment = instanceEnvironment;
    i->log = logMessage;
    if (eventModeUsed) {
        if (logMessage)
            logMessage(instanceEnvironment, fmi3Fatal, "logStatusFatal",
                       "fmi3InstantiateCoSimulation: this FMU has no event mode (hasEventMode=false)");
        free(i);
        return NULL;
    }
    /* a resource path ends with a separator; the slave takes the folder */
    char *resources = strdup(resourcePath && resourcePath[0] ? resourcePath : ".");
    size_t n = resources ? strlen(resources) : 0;
    while (n > 1 && resources[n - 1] == '/') resources[--n] = '\0';
    i->slave = resources ? slave_create(&FMI3, instanceName, resources, instantiationToken, visible, loggingOn, emit, i)
                         : NULL;
    free(resources);
    if (!i->slave) {
        free(i);
        return NULL;
    }
    return i;
}

void fmi3FreeInstance(fmi3Instance instance) {
    if (!instance) return;
    slave_free(SLAVE(instance));
    free(instance);
}

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[]) {
    CHECK(instance);
    slave_set_logging(SLAVE(instance), loggingOn, nCategories, categories);
    return fmi3OK;
}

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                       fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    CHECK(instance);
    int status = slave_setup(SLAVE(instance), startTime, stopTimeDefined, stopTime, toleranceDefined, tolerance, 0);
    if (status >= ST_ERROR) return (fmi3Status)status;
    int entered = slave_call(SLAVE(instance), M_ENTER_INIT, NULL, 0);
    return (fmi3Status)(entered > status ? entered : status);
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
    CHECK(instance);
    return (fmi3Status)slave_call(SLAVE(instance), M_EXIT_INIT, NULL, 0);
}

fmi3Status fmi3Terminate(fmi3Instance instance) {
    CHECK(instance);
    return (fmi3Status)slave_call(SLAVE(instance), M_TERMINATE, NULL, 0);
}

fmi3Status fmi3Reset(fmi3Instance instance) {
    CHECK(instance);
    return (fmi3Status)slave_reset(SLAVE(instance));
}

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint,
                      fmi3Float64 communicationStepSize, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                      fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn,
                      fmi3Float64 *lastSuccessfulTime) {
    CHECK(instance);
    int terminate = 0;
    int status = slave_do_step(SLAVE(instance), currentCommunicationPoint, communicationStepSize, &terminate);
    if (eventHandlingNeeded) *eventHandlingNeeded = fmi3False;
    if (terminateSimulation) *terminateSimulation = terminate ? fmi3True : fmi3False;
    if (earlyReturn) *earlyReturn = fmi3False;
    if (lastSuccessfulTime)
        *lastSuccessfulTime = status <= ST_WARNING ? currentCommunicationPoint + communicationStepSize
                                                   : currentCommunicationPoint;
    return (fmi3Status)status;
}

/* ---- values: scalars only, so nValues must equal nValueReferences ------------------ */
static fmi3Status sizes(fmi3Instance instance, size_t nvr, size_t nValues, const char *function) {
    if (nvr == nValues) return fmi3OK;
    return (fmi3Status)slave_log(SLAVE(instance), ST_ERROR, function,
                                 "%zu values for %zu value references: every variable here is a scalar", nValues, nvr);
}

#define GETTER(Name, ctype, method, kind)                                                                       \
    fmi3Status fmi3Get##Name(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, ctype values[], \
                             size_t nValues) {                                                                  \
        CHECK(instance);                                                                                        \
        if (sizes(instance, nvr, nValues, "Get" #Name)) return fmi3Error;                                       \
        return (fmi3Status)slave_get(SLAVE(instance), method, vr, nvr, (void *)values, kind);                   \
    }
#define SETTER(Name, ctype, method, kind)                                                                       \
    fmi3Status fmi3Set##Name(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,                  \
                             const ctype values[], size_t nValues) {                                            \
        CHECK(instance);                                                                                        \
        if (sizes(instance, nvr, nValues, "Set" #Name)) return fmi3Error;                                       \
        return (fmi3Status)slave_set(SLAVE(instance), method, vr, nvr, values, kind);                           \
    }
GETTER(Float64, fmi3Float64, M_GET_REAL, V_DOUBLE)
GETTER(Int32, fmi3Int32, M_GET_INT, V_INT32)
GETTER(Int64, fmi3Int64, M_GET_INT64, V_INT64)
GETTER(Boolean, fmi3Boolean, M_GET_BOOL, V_BYTE_BOOL)
GETTER(String, fmi3String, M_GET_STRING, V_STRING)
SETTER(Float64, fmi3Float64, M_SET_REAL, V_DOUBLE)
SETTER(Int32, fmi3Int32, M_SET_INT, V_INT32)
SETTER(Int64, fmi3Int64, M_SET_INT64, V_INT64)
SETTER(Boolean, fmi3Boolean, M_SET_BOOL, V_BYTE_BOOL)
SETTER(String, fmi3String, M_SET_STRING, V_STRING)

/* ---- FMU state ---------------------------------------------------------------------- */
fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    CHECK(instance && FMUState);
    return (fmi3Status)slave_get_state(SLAVE(instance), (FmuState **)FMUState);
}

fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState) {
    CHECK(instance);
    return (fmi3Status)slave_set_state(SLAVE(instance), FMUState);
}

fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    CHECK(instance);
    return (fmi3Status)slave_free_state(SLAVE(instance), (FmuState **)FMUState);
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState, size_t *size) {
    CHECK(instance && size);
    return (fmi3Status)slave_state_size(SLAVE(instance), FMUState, size);
}

fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState, fmi3Byte serializedState[],
                                 size_t size) {
    CHECK(instance && serializedState);
    return (fmi3Status)slave_serialize(SLAVE(instance), FMUState, (char *)serializedState, size);
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[], size_t size,
                                   fmi3FMUState *FMUState) {
    CHECK(instance && serializedState && FMUState);
    return (fmi3Status)slave_deserialize(SLAVE(instance), (const char *)serializedState, size,
                                         (FmuState **)FMUState);
}

/* ---- what this FMU does not do (its modelDescription says so): Error, logged ---------- */
static fmi3Status unsupported(fmi3Instance instance, const char *function) {
    CHECK(instance);
    return (fmi3Status)slave_log(SLAVE(instance), ST_ERROR, function + 4,
                                 "not supported by this FMU (co-simulation in Step Mode, Float64, Int32, Int64, "
                                 "Boolean and String variables; see modelDescription.xml)");
}

#define UNSUPPORTED(name, ...) \
    fmi3Status name(fmi3Instance instance, __VA_ARGS__) { return unsupported(instance, #name); }
#define UNSUPPORTED0(name) \
    fmi3Status name(fmi3Instance instance) { return unsupported(instance, #name); }
#define UNSUPPORTED_ARRAY(Type, ctype)                                                                        \
    UNSUPPORTED(fmi3Get##Type, const fmi3ValueReference vr[], size_t nvr, ctype values[], size_t nValues)    \
    UNSUPPORTED(fmi3Set##Type, const fmi3ValueReference vr[], size_t nvr, const ctype values[], size_t nValues)

UNSUPPORTED_ARRAY(Float32, fmi3Float32)
UNSUPPORTED_ARRAY(Int8, fmi3Int8)
UNSUPPORTED_ARRAY(UInt8, fmi3UInt8)
UNSUPPORTED_ARRAY(Int16, fmi3Int16)
UNSUPPORTED_ARRAY(UInt16, fmi3UInt16)
UNSUPPORTED_ARRAY(UInt32, fmi3UInt32)
UNSUPPORTED_ARRAY(UInt64, fmi3UInt64)
UNSUPPORTED(fmi3GetBinary, const fmi3ValueReference vr[], size_t nvr, size_t valueSizes[], fmi3Binary values[],
            size_t nValues)
UNSUPPORTED(fmi3SetBinary, const fmi3ValueReference vr[], size_t nvr, const size_t valueSizes[],
            const fmi3Binary values[], size_t nValues)
UNSUPPORTED(fmi3GetClock, const fmi3ValueReference vr[], size_t nvr, fmi3Clock values[])
UNSUPPORTED(fmi3SetClock, const fmi3ValueReference vr[], size_t nvr, const fmi3Clock values[])
UNSUPPORTED(fmi3GetNumberOfVariableDependencies, fmi3ValueReference valueReference, size_t *nDependencies)
UNSUPPORTED(fmi3GetVariableDependencies, fmi3ValueReference dependent, size_t elementIndicesOfDependent[],
            fmi3ValueReference independents[], size_t elementIndicesOfIndependents[],
            fmi3DependencyKind dependencyKinds[], size_t nDependencies)
UNSUPPORTED(fmi3GetDirectionalDerivative, const fmi3ValueReference unknowns[], size_t nUnknowns,
            const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[], size_t nSeed,
            fmi3Float64 sensitivity[], size_t nSensitivity)
UNSUPPORTED(fmi3GetAdjointDerivative, const fmi3ValueReference unknowns[], size_t nUnknowns,
            const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[], size_t nSeed,
            fmi3Float64 sensitivity[], size_t nSensitivity)
UNSUPPORTED0(fmi3EnterConfigurationMode)
UNSUPPORTED0(fmi3ExitConfigurationMode)
UNSUPPORTED0(fmi3EnterEventMode)
UNSUPPORTED0(fmi3EnterStepMode)
UNSUPPORTED0(fmi3EnterContinuousTimeMode)
UNSUPPORTED0(fmi3EvaluateDiscreteStates)
UNSUPPORTED(fmi3GetIntervalDecimal, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 intervals[],
            fmi3IntervalQualifier qualifiers[])
UNSUPPORTED(fmi3GetIntervalFraction, const fmi3ValueReference vr[], size_t nvr, fmi3UInt64 counters[],
            fmi3UInt64 resolutions[], fmi3IntervalQualifier qualifiers[])
UNSUPPORTED(fmi3GetShiftDecimal, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 shifts[])
UNSUPPORTED(fmi3GetShiftFraction, const fmi3ValueReference vr[], size_t nvr, fmi3UInt64 counters[],
            fmi3UInt64 resolutions[])
UNSUPPORTED(fmi3SetIntervalDecimal, const fmi3ValueReference vr[], size_t nvr, const fmi3Float64 intervals[])
UNSUPPORTED(fmi3SetIntervalFraction, const fmi3ValueReference vr[], size_t nvr, const fmi3UInt64 counters[],
            const fmi3UInt64 resolutions[])
UNSUPPORTED(fmi3SetShiftDecimal, const fmi3ValueReference vr[], size_t nvr, const fmi3Float64 shifts[])
UNSUPPORTED(fmi3SetShiftFraction, const fmi3ValueReference vr[], size_t nvr, const fmi3UInt64 counters[],
            const fmi3UInt64 resolutions[])
UNSUPPORTED(fmi3UpdateDiscreteStates, fmi3Boolean *discreteStatesNeedUpdate, fmi3Boolean *terminateSimulation,
            fmi3Boolean *nominalsOfContinuousStatesChanged, fmi3Boolean *valuesOfContinuousStatesChanged,
            fmi3Boolean *nextEventTimeDefined, fmi3Float64 *nextEventTime)
UNSUPPORTED(fmi3CompletedIntegratorStep, fmi3Boolean noSetFMUStatePriorToCurrentPoint, fmi3Boolean *enterEventMode,
            fmi3Boolean *terminateSimulation)
UNSUPPORTED(fmi3SetTime, fmi3Float64 time)
UNSUPPORTED(fmi3SetContinuousStates, const fmi3Float64 continuousStates[], size_t nContinuousStates)
UNSUPPORTED(fmi3GetContinuousStateDerivatives, fmi3Float64 derivatives[], size_t nContinuousStates)
UNSUPPORTED(fmi3GetEventIndicators, fmi3Float64 eventIndicators[], size_t nEventIndicators)
UNSUPPORTED(fmi3GetContinuousStates, fmi3Float64 continuousStates[], size_t nContinuousStates)
UNSUPPORTED(fmi3GetNominalsOfContinuousStates, fmi3Float64 nominals[], size_t nContinuousStates)
UNSUPPORTED(fmi3GetNumberOfEventIndicators, size_t *nEventIndicators)
UNSUPPORTED(fmi3GetNumberOfContinuousStates, size_t *nContinuousStates)
UNSUPPORTED(fmi3GetOutputDerivatives, const fmi3ValueReference vr[], size_t nvr, const fmi3Int32 orders[],
            fmi3Float64 values[], size_t nValues)
UNSUPPORTED(fmi3ActivateModelPartition, fmi3ValueReference clockReference, fmi3Float64 activationTime)

/* no instance to log to: these refuse through the callback they are given */
fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage) {
    if (logMessage)
        logMessage(instanceEnvironment, fmi3Fatal, "logStatusFatal",
                   "fmi3InstantiateModelExchange: this FMU is for co-simulation only");
    return NULL;
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String instantiationToken,
                                               fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                               fmi3InstanceEnvironment instanceEnvironment,
                                               fmi3LogMessageCallback logMessage,
                                               fmi3ClockUpdateCallback clockUpdate,
                                               fmi3LockPreemptionCallback lockPreemption,
                                               fmi3UnlockPreemptionCallback unlockPreemption) {
    if (logMessage)
        logMessage(instanceEnvironment, fmi3Fatal, "logStatusFatal",
                   "fmi3InstantiateScheduledExecution: this FMU is for co-simulation only");
    return NULL;
}
