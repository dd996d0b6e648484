/* A plain C host for FMI 2.0 and 3.0 co-simulation FMUs that leaves as a C program does:
 * it frees what it made and returns from main (no _Exit). tests/test_native.py compiles it.
 * The two versions differ in a table of functions, as in fmpy's wrappers.
 *
 *     fmi_host 2|3 run [--dlclose] [--exit] DIR...   instantiate every unzipped FMU in DIR...,
 *                                                    10 steps, free (dlclose), return 0 / exit(0)
 *     fmi_host 2|3 reload N DIR                      N times: load, instantiate, 10 steps, free, dlclose
 *     fmi_host 2|3 statuses DIR VR_FIXED VR_INPUT    the statuses the standard asks for, one line each
 *
 * DIR holds modelDescription.xml, binaries/ and resources/; the model identifier is DIR's
 * last component, the GUID is read from modelDescription.xml. Messages go to stderr as
 * "[status] text". Exit status: 0 done, 2 usage, 3 load, 4 instantiate, 5 a call failed.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <stdarg.h>
#include <stdbool.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef void *Instance;
typedef struct {
    void *lib;
    Instance c;
    int version;
    /* one table for both versions: each entry adapts the version's signature */
    int (*get_real)(void *lib, Instance c, const unsigned *vr, size_t n, double *v);
    int (*set_real)(void *lib, Instance c, const unsigned *vr, size_t n, const double *v);
} Fmu;

static int n_messages;
static void logger2(void *env, const char *name, int status, const char *category, const char *message, ...) {
    va_list ap;
    va_start(ap, message);
    fprintf(stderr, "[%d] ", status);
    vfprintf(stderr, message, ap);
    fputc('\n', stderr);
    va_end(ap);
    n_messages++;
}
static void logger3(void *env, int status, const char *category, const char *message) {
    fprintf(stderr, "[%d] %s\n", status, message);
    n_messages++;
}

typedef struct {
    void (*logger)(void *, const char *, int, const char *, const char *, ...);
    void *(*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void *);
    void (*stepFinished)(void *, int);
    void *componentEnvironment;
} Callbacks2;
static Callbacks2 callbacks2 = {logger2, calloc, free, NULL, NULL};

#define SYM(type, name) ((type)symbol(lib, name))
static void *symbol(void *lib, const char *name) {
    void *p = dlsym(lib, name);
    if (!p) {
        fprintf(stderr, "no %s\n", name);
        exit(3);
    }
    return p;
}

/* ---- the table ---------------------------------------------------------------------- */
static int get2(void *lib, Instance c, const unsigned *vr, size_t n, double *v) {
    return SYM(int (*)(Instance, const unsigned *, size_t, double *), "fmi2GetReal")(c, vr, n, v);
}
static int set2(void *lib, Instance c, const unsigned *vr, size_t n, const double *v) {
    return SYM(int (*)(Instance, const unsigned *, size_t, const double *), "fmi2SetReal")(c, vr, n, v);
}
static int get3(void *lib, Instance c, const unsigned *vr, size_t n, double *v) {
    return SYM(int (*)(Instance, const unsigned *, size_t, double *, size_t), "fmi3GetFloat64")(c, vr, n, v, n);
}
static int set3(void *lib, Instance c, const unsigned *vr, size_t n, const double *v) {
    return SYM(int (*)(Instance, const unsigned *, size_t, const double *, size_t), "fmi3SetFloat64")(c, vr, n, v, n);
}

static void guid_of(const char *dir, int version, char *guid, size_t size) {
    char path[8400], text[1 << 16];
    snprintf(path, sizeof path, "%s/modelDescription.xml", dir);
    FILE *f = fopen(path, "r");
    size_t n = f ? fread(text, 1, sizeof text - 1, f) : 0;
    if (f) fclose(f);
    text[n] = '\0';
    const char *key = version == 2 ? "guid=\"" : "instantiationToken=\"";
    const char *p = strstr(text, key);
    guid[0] = '\0';
    if (p) {
        p += strlen(key);
        size_t k = strcspn(p, "\"");
        snprintf(guid, size, "%.*s", (int)(k < size ? k : size - 1), p);
    }
}

static const char *identifier_of(const char *dir) {
    const char *slash = strrchr(dir, '/');
    return slash ? slash + 1 : dir;
}

/* load and instantiate (logging off: warnings and errors must reach the logger anyway) */
static int open_fmu(Fmu *f, int version, const char *relative, const char *guid_override) {
    char path[8400], uri[8400], guid[256], dir[4096];
    if (!realpath(relative, dir)) {
        fprintf(stderr, "no folder %s\n", relative);
        return 2;
    }
    const char *id = identifier_of(dir);
    snprintf(path, sizeof path, "%s/binaries/%s/%s.so", dir, version == 2 ? "linux64" : "x86_64-linux", id);
    f->version = version;
    f->lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!f->lib) {
        fprintf(stderr, "dlopen: %s\n", dlerror());
        return 3;
    }
    void *lib = f->lib;
    guid_of(dir, version, guid, sizeof guid);
    if (guid_override) snprintf(guid, sizeof guid, "%s", guid_override);
    if (version == 2) {
        snprintf(uri, sizeof uri, "file://%s/resources", dir);
        f->c = SYM(Instance(*)(const char *, int, const char *, const char *, const Callbacks2 *, int, int),
                   "fmi2Instantiate")(id, 1, guid, uri, &callbacks2, 0, 0);
        f->get_real = get2;
        f->set_real = set2;
    } else {
        snprintf(uri, sizeof uri, "%s/resources/", dir);
        f->c = SYM(Instance(*)(const char *, const char *, const char *, bool, bool, bool, bool, const unsigned *,
                               size_t, void *, void (*)(void *, int, const char *, const char *), void *),
                   "fmi3InstantiateCoSimulation")(id, guid, uri, 0, 0, 0, 0, NULL, 0, NULL, logger3, NULL);
        f->get_real = get3;
        f->set_real = set3;
    }
    return f->c ? 0 : 4;
}

static int initialize(Fmu *f) {
    void *lib = f->lib;
    if (f->version == 2)
        return SYM(int (*)(Instance, int, double, double, int, double), "fmi2SetupExperiment")(f->c, 0, 0.0, 0.0, 0, 0.0) ||
               SYM(int (*)(Instance), "fmi2EnterInitializationMode")(f->c) ||
               SYM(int (*)(Instance), "fmi2ExitInitializationMode")(f->c);
    return SYM(int (*)(Instance, bool, double, double, bool, double), "fmi3EnterInitializationMode")(f->c, 0, 0.0, 0.0, 0, 0.0) ||
           SYM(int (*)(Instance), "fmi3ExitInitializationMode")(f->c);
}

static int step(Fmu *f, double t, double h) {
    void *lib = f->lib;
    if (f->version == 2) return SYM(int (*)(Instance, double, double, int), "fmi2DoStep")(f->c, t, h, 1);
    bool event, terminate, early;
    double last;
    return SYM(int (*)(Instance, double, double, bool, bool *, bool *, bool *, double *), "fmi3DoStep")(
        f->c, t, h, 1, &event, &terminate, &early, &last);
}

static void close_fmu(Fmu *f, int unload) {
    void *lib = f->lib;
    if (f->version == 2) {
        SYM(int (*)(Instance), "fmi2Terminate")(f->c);
        SYM(void (*)(Instance), "fmi2FreeInstance")(f->c);
    } else {
        SYM(int (*)(Instance), "fmi3Terminate")(f->c);
        SYM(void (*)(Instance), "fmi3FreeInstance")(f->c);
    }
    if (unload) dlclose(f->lib);
}

static int run_steps(Fmu *fmus, int n) {
    for (int k = 0; k < 10; k++)
        for (int i = 0; i < n; i++)
            if (step(&fmus[i], k * 1e-3, 1e-3) > 1) return 5;
    return 0;
}

/* ---- modes ----------------------------------------------------------------------------- */
static int run(int version, int argc, char **argv) {
    int unload = 0, by_exit = 0, n = 0;
    Fmu fmus[8];
    for (int i = 0; i < argc; i++) {
        if (strcmp(argv[i], "--dlclose") == 0) unload = 1;
        else if (strcmp(argv[i], "--exit") == 0) by_exit = 1;
        else if (n < 8) {
            int status = open_fmu(&fmus[n], version, argv[i], NULL);
            if (status || initialize(&fmus[n])) return status ? status : 5;
            n++;
        }
    }
    if (run_steps(fmus, n)) return 5;
    for (int i = 0; i < n; i++) close_fmu(&fmus[i], unload);
    printf("ran %d FMU(s)%s\n", n, unload ? ", unloaded" : "");
    fflush(stdout);
    if (by_exit) exit(0);
    return 0;
}

static int reload(int version, int times, const char *dir) {
    for (int k = 0; k < times; k++) {
        Fmu f;
        int status = open_fmu(&f, version, dir, NULL);
        if (status || initialize(&f)) return status ? status : 5;
        if (run_steps(&f, 1)) return 5;
        close_fmu(&f, 1);
    }
    printf("reloaded %d times\n", times);
    return 0;
}

static int statuses(int version, const char *dir, unsigned vr_fixed, unsigned vr_input) {
    Fmu f;
    int status = open_fmu(&f, version, dir, "not-the-guid");
    printf("wrong guid: %s, %d message(s)\n", status == 4 ? "refused" : "accepted", n_messages);
    if (status == 0) close_fmu(&f, 0);
    if ((status = open_fmu(&f, version, dir, NULL)) != 0 || initialize(&f)) return status ? status : 5;
    void *lib = f.lib;
    double value = 0.3, nan = 0.0 / 0.0;
    printf("fixed parameter after initialization: status %d\n", f.set_real(lib, f.c, &vr_fixed, 1, &value));
    printf("NaN input: status %d\n", f.set_real(lib, f.c, &vr_input, 1, &nan));
    value = 0.1;
    printf("finite input: status %d\n", f.set_real(lib, f.c, &vr_input, 1, &value));
    printf("step after a refused setter: status %d\n", step(&f, 0.0, 1e-3));
    void *state = NULL;
    const char *get = version == 2 ? "fmi2GetFMUstate" : "fmi3GetFMUState";
    const char *release = version == 2 ? "fmi2FreeFMUstate" : "fmi3FreeFMUState";
    int got = SYM(int (*)(Instance, void **), get)(f.c, &state);
    int freed = SYM(int (*)(Instance, void **), release)(f.c, &state);
    printf("state: get %d, free %d, pointer after free %s\n", got, freed, state ? "set" : "NULL");
    close_fmu(&f, 1);
    return 0;
}

int main(int argc, char **argv) {
    if (argc < 4) {
        fprintf(stderr, "usage: fmi_host 2|3 run|reload|statuses ...\n");
        return 2;
    }
    int version = atoi(argv[1]);
    if (strcmp(argv[2], "run") == 0) return run(version, argc - 3, argv + 3);
    if (strcmp(argv[2], "reload") == 0 && argc == 5) return reload(version, atoi(argv[3]), argv[4]);
    if (strcmp(argv[2], "statuses") == 0 && argc == 6)
        return statuses(version, argv[3], (unsigned)atoi(argv[4]), (unsigned)atoi(argv[5]));
    fprintf(stderr, "usage: fmi_host 2|3 run|reload|statuses ...\n");
    return 2;
}
