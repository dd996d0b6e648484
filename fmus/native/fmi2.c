/* The FMI 2.0 co-simulation API over a pythonfmu (Fmi2Slave) slave object: slave.c does
 * the work; this file maps FMI 2.0's functions, types and logger onto it. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "slave.h"

static const SlaveNames FMI2 = {
    2, "Fmi2Slave", "fmi2", 1,
    {[M_SETUP] = "setup_experiment", [M_ENTER_INIT] = "enter_initialization_mode",
     [M_EXIT_INIT] = "exit_initialization_mode", [M_DO_STEP] = "do_step", [M_TERMINATE] = "terminate",
     [M_GET_REAL] = "get_real", [M_GET_INT] = "get_integer", [M_GET_BOOL] = "get_boolean",
     [M_GET_STRING] = "get_string", [M_SET_REAL] = "set_real", [M_SET_INT] = "set_integer",
     [M_SET_BOOL] = "set_boolean", [M_SET_STRING] = "set_string", [M_GET_STATE] = "_get_fmu_state",
     [M_SET_STATE] = "_set_fmu_state", [M_TO_BYTES] = "_fmu_state_to_bytes",
     [M_FROM_BYTES] = "_fmu_state_from_bytes"}};

typedef struct {
    fmi2CallbackFunctions callbacks;
    Slave *slave;
} Component;

#define SLAVE(c) (((Component *)(c))->slave)
#define CHECK(c)                     \
    do {                             \
        if (!(c)) return fmi2Error;  \
    } while (0)

/* The slave's messages are printf formats (pythonfmu's convention: "%" doubled). */
static void emit(void *host, const char *instance, int status, const char *category, const char *text) {
    const fmi2CallbackFunctions *cb = host;
    if (cb->logger) cb->logger(cb->componentEnvironment, instance, (fmi2Status)status, category, text);
}

/* "file:///a%20b/resources" -> "/a b/resources" */
static char *uri_to_path(const char *uri) {
    if (!uri) return NULL;
    const char *p = uri;
    if (strncmp(p, "file://localhost/", 17) == 0) p += 16;
    else if (strncmp(p, "file:///", 8) == 0) p += 7;
    else if (strncmp(p, "file:/", 6) == 0) p += 5;
    char *path = malloc(strlen(p) + 1), *q = path;
    if (!path) return NULL;
    for (; *p; p++) {
        unsigned hex;
        if (p[0] == '%' && p[1] && p[2] && sscanf(p + 1, "%2x", &hex) == 1) {
            *q++ = (char)hex;
            p += 2;
        } else {
            *q++ = *p;
        }
    }
    while (q > path + 1 && q[-1] == '/') q--;
    *q = '\0';
    return path;
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    Component *c = calloc(1, sizeof *c);
    if (!c) return NULL;
    if (functions) c->callbacks = *functions;
    if (fmuType != fmi2CoSimulation) {
        if (c->callbacks.logger)
            c->callbacks.logger(c->callbacks.componentEnvironment, instanceName, fmi2Fatal, "logStatusFatal",
                                "fmi2Instantiate: this FMU is for co-simulation only (fmi2CoSimulation)");
        free(c);
        return NULL;
    }
    char *resources = uri_to_path(fmuResourceLocation);
    c->slave = slave_create(&FMI2, instanceName, resources ? resources : ".", fmuGUID, visible, loggingOn, emit,
                            &c->callbacks);
    free(resources);
    if (!c->slave) {
        free(c);
        return NULL;
    }
    return c;
}

void fmi2FreeInstance(fmi2Component c) {
    if (!c) return;
    slave_free(SLAVE(c));
    free(c);
}

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    CHECK(c);
    slave_set_logging(SLAVE(c), loggingOn, nCategories, categories);
    return fmi2OK;
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    CHECK(c);
    return (fmi2Status)slave_setup(SLAVE(c), startTime, stopTimeDefined, stopTime, toleranceDefined, tolerance, 1);
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    CHECK(c);
    return (fmi2Status)slave_call(SLAVE(c), M_ENTER_INIT, NULL, 0);
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    CHECK(c);
    return (fmi2Status)slave_call(SLAVE(c), M_EXIT_INIT, NULL, 0);
}

fmi2Status fmi2Terminate(fmi2Component c) {
    CHECK(c);
    return (fmi2Status)slave_call(SLAVE(c), M_TERMINATE, NULL, 0);
}

fmi2Status fmi2Reset(fmi2Component c) {
    CHECK(c);
    return (fmi2Status)slave_reset(SLAVE(c));
}

/* ---- values ------------------------------------------------------------------------ */
fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    CHECK(c);
    return (fmi2Status)slave_get(SLAVE(c), M_GET_REAL, vr, nvr, value, V_DOUBLE);
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    CHECK(c);
    return (fmi2Status)slave_get(SLAVE(c), M_GET_INT, vr, nvr, value, V_INT32);
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]) {
    CHECK(c);
    return (fmi2Status)slave_get(SLAVE(c), M_GET_BOOL, vr, nvr, value, V_INT_BOOL);
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]) {
    CHECK(c);
    return (fmi2Status)slave_get(SLAVE(c), M_GET_STRING, vr, nvr, (void *)value, V_STRING);
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    CHECK(c);
    return (fmi2Status)slave_set(SLAVE(c), M_SET_REAL, vr, nvr, value, V_DOUBLE);
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[]) {
    CHECK(c);
    return (fmi2Status)slave_set(SLAVE(c), M_SET_INT, vr, nvr, value, V_INT32);
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[]) {
    CHECK(c);
    return (fmi2Status)slave_set(SLAVE(c), M_SET_BOOL, vr, nvr, value, V_INT_BOOL);
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]) {
    CHECK(c);
    return (fmi2Status)slave_set(SLAVE(c), M_SET_STRING, vr, nvr, value, V_STRING);
}

/* ---- stepping ---------------------------------------------------------------------- */
fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    (void)noSetFMUStatePriorToCurrentPoint;
    CHECK(c);
    return (fmi2Status)slave_do_step(SLAVE(c), currentCommunicationPoint, communicationStepSize, NULL);
}

fmi2Status fmi2CancelStep(fmi2Component c) {
    CHECK(c);
    return (fmi2Status)slave_log(SLAVE(c), ST_ERROR, "CancelStep", "steps are never asynchronous here");
}

static fmi2Status no_status(fmi2Component c, const char *function) {
    CHECK(c);
    return (fmi2Status)slave_log(SLAVE(c), ST_DISCARD, function, "no status to report (steps are synchronous)");
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    (void)s, (void)value;
    return no_status(c, "GetStatus");
}
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    (void)s, (void)value;
    return no_status(c, "GetRealStatus");
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    (void)s, (void)value;
    return no_status(c, "GetIntegerStatus");
}
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    (void)s, (void)value;
    return no_status(c, "GetBooleanStatus");
}
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    (void)s, (void)value;
    return no_status(c, "GetStringStatus");
}

static fmi2Status unsupported(fmi2Component c, const char *function) {
    CHECK(c);
    return (fmi2Status)slave_log(SLAVE(c), ST_ERROR, function, "not supported by this FMU (see modelDescription.xml)");
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    (void)vr, (void)nvr, (void)order, (void)value;
    return unsupported(c, "SetRealInputDerivatives");
}
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    (void)vr, (void)nvr, (void)order, (void)value;
    return unsupported(c, "GetRealOutputDerivatives");
}
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[]) {
    (void)vUnknown_ref, (void)nUnknown, (void)vKnown_ref, (void)nKnown, (void)dvKnown, (void)dvUnknown;
    return unsupported(c, "GetDirectionalDerivative");
}

/* ---- FMU state ---------------------------------------------------------------------- */
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    CHECK(c && FMUstate);
    return (fmi2Status)slave_get_state(SLAVE(c), (FmuState **)FMUstate);
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
    CHECK(c);
    return (fmi2Status)slave_set_state(SLAVE(c), FMUstate);
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    CHECK(c);
    return (fmi2Status)slave_free_state(SLAVE(c), (FmuState **)FMUstate);
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size) {
    CHECK(c && size);
    return (fmi2Status)slave_state_size(SLAVE(c), FMUstate, size);
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size) {
    CHECK(c && serializedState);
    return (fmi2Status)slave_serialize(SLAVE(c), FMUstate, serializedState, size);
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate) {
    CHECK(c && serializedState && FMUstate);
    return (fmi2Status)slave_deserialize(SLAVE(c), serializedState, size, (FmuState **)FMUstate);
}
