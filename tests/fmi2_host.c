/* A minimal FMI 2.0 co-simulation host in C, with no Python of its own: what a
 * non-Python master does with our FMUs (tests/test_fmus.py compiles and runs it). */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>

typedef void *fmi2Component;
typedef unsigned int fmi2ValueReference;
typedef struct {
    void (*logger)(void *, const char *, int, const char *, const char *, ...);
    void *(*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void *);
    void (*stepFinished)(void *, int);
    void *componentEnvironment;
} fmi2CallbackFunctions;

static void logger(void *env, const char *name, int status, const char *category, const char *message, ...) {
    va_list ap;
    va_start(ap, message);
    fprintf(stderr, "[%s status=%d] ", name, status);
    vfprintf(stderr, message, ap);
    fputc('\n', stderr);
    va_end(ap);
}

#define LOAD(name) name##_t name = (name##_t)dlsym(lib, #name); if (!name) { fprintf(stderr, "no %s\n", #name); return 3; }
typedef fmi2Component (*fmi2Instantiate_t)(const char *, int, const char *, const char *, const fmi2CallbackFunctions *, int, int);
typedef int (*fmi2SetupExperiment_t)(fmi2Component, int, double, double, int, double);
typedef int (*fmi2EnterInitializationMode_t)(fmi2Component);
typedef int (*fmi2ExitInitializationMode_t)(fmi2Component);
typedef int (*fmi2SetReal_t)(fmi2Component, const fmi2ValueReference *, size_t, const double *);
typedef int (*fmi2GetReal_t)(fmi2Component, const fmi2ValueReference *, size_t, double *);
typedef int (*fmi2DoStep_t)(fmi2Component, double, double, int);
typedef int (*fmi2Terminate_t)(fmi2Component);
typedef void (*fmi2FreeInstance_t)(fmi2Component);

/* host LIBRARY RESOURCE_URI GUID VR_IN VR_OUT N U : prints VR_OUT after each of N steps with input U */
int main(int argc, char **argv) {
    if (argc != 8) { fprintf(stderr, "usage: host lib uri guid vr_in vr_out n u\n"); return 2; }
    void *lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib) { fprintf(stderr, "dlopen: %s\n", dlerror()); return 3; }
    LOAD(fmi2Instantiate) LOAD(fmi2SetupExperiment) LOAD(fmi2EnterInitializationMode)
    LOAD(fmi2ExitInitializationMode) LOAD(fmi2SetReal) LOAD(fmi2GetReal) LOAD(fmi2DoStep)
    LOAD(fmi2Terminate) LOAD(fmi2FreeInstance)
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    fmi2Component c = fmi2Instantiate("chost", 1, argv[3], argv[2], &cb, 0, 1);
    if (!c) { fprintf(stderr, "fmi2Instantiate failed\n"); return 4; }
    fmi2ValueReference vin = (fmi2ValueReference)atoi(argv[4]), vout = (fmi2ValueReference)atoi(argv[5]);
    int n = atoi(argv[6]);
    double u = atof(argv[7]), y, h = 1e-3;
    if (fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0) || fmi2EnterInitializationMode(c) || fmi2ExitInitializationMode(c)) return 5;
    for (int k = 0; k < n; k++) {
        if (fmi2SetReal(c, &vin, 1, &u) || fmi2DoStep(c, k * h, h, 1) || fmi2GetReal(c, &vout, 1, &y)) return 6;
        printf("%.17g\n", y);
    }
    fmi2Terminate(c);
    fmi2FreeInstance(c);
    fflush(stdout);
    _Exit(0); /* pythonfmu's library can abort in exit() (tests/conftest.py) */
}
