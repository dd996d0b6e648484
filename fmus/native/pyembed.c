/* Finding, starting and reaching CPython from the FMU's library (see pyembed.h).
 *
 * Lifetime: the interpreter is started at most once per process, by the first
 * instantiation in a process without Python, and never finalized: a host may free
 * instances, dlclose this library, load it again, return from main or call exit()
 * in any order. A libpython this library opened is opened RTLD_NODELETE, so it
 * stays mapped (with its interpreter) when this library is unloaded; this library
 * registers no destructor and no atexit handler. Python objects created here are
 * owned by instances and released at fmi2FreeInstance / fmi3FreeInstance.
 */
#define _GNU_SOURCE
#include "pyembed.h"

#include <dlfcn.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "helpers.inc" /* HELPERS_SOURCE: fmus/native/helpers.py as a C string (fmus/build.py) */

PyApi py;

static pthread_mutex_t ready_lock = PTHREAD_MUTEX_INITIALIZER;
static int api_ready;
static PyObject *helpers;

/* ---- resolving the API ------------------------------------------------------------ */
static int resolve(void *handle, char *why, size_t why_size) {
#define PYEMBED_RESOLVE(ret, name, params)                                                     \
    py.name = (ret(*) params)dlsym(handle, #name);                                             \
    if (!py.name) {                                                                            \
        snprintf(why, why_size, "this Python has no %s (a CPython 3.11 or later is needed)", #name); \
        return -1;                                                                             \
    }
    PYEMBED_FUNCTIONS(PYEMBED_RESOLVE)
#undef PYEMBED_RESOLVE
    py.None = (PyObject *)dlsym(handle, "_Py_NoneStruct");
    py.True = (PyObject *)dlsym(handle, "_Py_TrueStruct");
    py.False = (PyObject *)dlsym(handle, "_Py_FalseStruct");
    if (!py.None || !py.True || !py.False) {
        snprintf(why, why_size, "this Python has no _Py_NoneStruct, _Py_TrueStruct or _Py_FalseStruct");
        return -1;
    }
    return 0;
}

/* ---- finding a CPython when the process has none ---------------------------------- */
static void chomp(char *s) {
    size_t n = strlen(s);
    while (n && (s[n - 1] == '\n' || s[n - 1] == '\r')) s[--n] = '\0';
}

/* resources/python_runtime.txt (standalone builds): "executable=..." and "libpython=..." */
static int read_runtime(const char *resources, char *exe, char *lib, size_t size) {
    char path[4096], line[4096];
    snprintf(path, sizeof path, "%s/python_runtime.txt", resources ? resources : ".");
    FILE *f = fopen(path, "r");
    if (!f) return -1;
    exe[0] = lib[0] = '\0';
    while (fgets(line, sizeof line, f)) {
        chomp(line);
        if (strncmp(line, "executable=", 11) == 0) snprintf(exe, size, "%s", line + 11);
        else if (strncmp(line, "libpython=", 10) == 0) snprintf(lib, size, "%s", line + 10);
    }
    fclose(f);
    return lib[0] ? 0 : -1;
}

/* Ask a python executable for its own path and its shared libpython. */
static int ask_python(const char *python, char *exe, char *lib, size_t size, char *why, size_t why_size) {
    char command[8192];
    if (strchr(python, '\'')) {
        snprintf(why, why_size, "the Python path %s contains a quote", python);
        return -1;
    }
    snprintf(command, sizeof command,
             "'%s' -c 'import os, sys, sysconfig as s; print(sys.executable); "
             "print(os.path.join(s.get_config_var(\"LIBDIR\") or \"\", s.get_config_var(\"INSTSONAME\") or \"\") "
             "if s.get_config_var(\"Py_ENABLE_SHARED\") else \"\")' 2>/dev/null",
             python);
    FILE *p = popen(command, "r");
    if (!p) {
        snprintf(why, why_size, "cannot run %s", python);
        return -1;
    }
    exe[0] = lib[0] = '\0';
    if (fgets(exe, (int)size, p)) chomp(exe);
    if (fgets(lib, (int)size, p)) chomp(lib);
    int status = pclose(p);
    if (status != 0 || !exe[0]) {
        snprintf(why, why_size, "%s did not run (exit status %d)", python, status);
        return -1;
    }
    if (!lib[0]) {
        snprintf(why, why_size,
                 "the Python at %s has no shared libpython (it was built without --enable-shared); "
                 "install one that has (Debian: the libpython3.X package) and name it in COSIM_FMU_PYTHON",
                 exe);
        return -1;
    }
    return 0;
}

/* The libpython to load: the build's record (standalone), else COSIM_FMU_PYTHON, else
 * python3 on PATH (or /usr/bin:/bin). Fills exe (the program name) and lib. */
static int locate(const char *resources, char *exe, char *lib, size_t size, char *why, size_t why_size) {
    if (read_runtime(resources, exe, lib, size) == 0) return 0;
    const char *named = getenv("COSIM_FMU_PYTHON");
    if (named && named[0]) return ask_python(named, exe, lib, size, why, why_size);
    const char *path = getenv("PATH");
    char dirs[8192], candidate[4096];
    snprintf(dirs, sizeof dirs, "%s", path && path[0] ? path : "/usr/local/bin:/usr/bin:/bin");
    for (char *save = NULL, *d = strtok_r(dirs, ":", &save); d; d = strtok_r(NULL, ":", &save)) {
        snprintf(candidate, sizeof candidate, "%s/python3", d);
        if (access(candidate, X_OK) == 0) return ask_python(candidate, exe, lib, size, why, why_size);
    }
    snprintf(why, why_size, "no Python in this process and none found: set COSIM_FMU_PYTHON to a python3 "
                            "executable (3.11 or later, with numpy), or put one on PATH");
    return -1;
}

static int start_interpreter(const char *exe) {
    if (exe && exe[0]) {
        /* the program name decides sys.prefix (and a virtual environment's site-packages) */
        static wchar_t *program; /* must outlive the interpreter: kept for the process */
        program = py.Py_DecodeLocale(exe, NULL);
        if (program) py.Py_SetProgramName(program);
    }
    py.Py_InitializeEx(0); /* 0: the host's signal handlers stay as they are */
    if (!py.Py_IsInitialized()) return -1;
    py.PyEval_SaveThread(); /* release the GIL: every call takes it with PyGILState_Ensure */
    return 0;
}

static int load_python(const char *resources, char *why, size_t why_size) {
    if (dlsym(RTLD_DEFAULT, "Py_IsInitialized")) /* a Python process, or Python made global before */
        return resolve(RTLD_DEFAULT, why, why_size);
    char exe[4096], lib[4096], detail[4096];
    if (locate(resources, exe, lib, sizeof exe, detail, sizeof detail) != 0) {
        snprintf(why, why_size, "%s", detail);
        return -1;
    }
    void *handle = dlopen(lib, RTLD_NOW | RTLD_GLOBAL | RTLD_NODELETE);
    if (!handle) {
        snprintf(why, why_size, "cannot load %s: %s", lib, dlerror());
        return -1;
    }
    if (resolve(handle, why, why_size) != 0) return -1;
    if (!py.Py_IsInitialized() && start_interpreter(exe) != 0) {
        snprintf(why, why_size, "the interpreter of %s did not start", lib);
        return -1;
    }
    return 0;
}

int pyembed_ready(const char *resources, char *why, size_t why_size) {
    pthread_mutex_lock(&ready_lock);
    int status = 0;
    if (!api_ready) {
        status = load_python(resources, why, why_size);
        if (status == 0) {
            if (!py.Py_IsInitialized()) { /* a process whose Python was finalized, or never started */
                snprintf(why, why_size, "the Python in this process is not initialized");
                status = -1;
            } else {
                api_ready = 1;
            }
        }
    } else if (!py.Py_IsInitialized()) {
        snprintf(why, why_size, "the Python in this process was finalized");
        status = -1;
    }
    pthread_mutex_unlock(&ready_lock);
    return status;
}

/* ---- helpers ------------------------------------------------------------------------ */
PyObject *pyembed_helpers(void) {
    if (helpers) return helpers;
    PyObject *builtins = py.PyImport_ImportModule("builtins");
    if (!builtins) return NULL;
    PyObject *exec = py.PyObject_GetAttrString(builtins, "exec");
    PyObject *namespace = py.PyDict_New();
    PyObject *source = py.PyUnicode_FromString(HELPERS_SOURCE);
    PyObject *result = NULL;
    if (exec && namespace && source) {
        py.PyDict_SetItemString(namespace, "__builtins__", builtins);
        PyObject *name = py.PyUnicode_FromString("ballscrew_native_helpers");
        if (name) {
            py.PyDict_SetItemString(namespace, "__name__", name);
            py.Py_DecRef(name);
        }
        PyObject *args[2] = {source, namespace};
        result = py.PyObject_Vectorcall(exec, args, 2, NULL);
    }
    if (result) {
        py.Py_DecRef(result);
        helpers = namespace; /* kept for the process (a few functions) */
        namespace = NULL;
    }
    if (namespace) py.Py_DecRef(namespace);
    if (source) py.Py_DecRef(source);
    if (exec) py.Py_DecRef(exec);
    py.Py_DecRef(builtins);
    return helpers;
}

char *pyembed_exception_text(int *refusal) {
    PyObject *kind = NULL, *value = NULL, *tb = NULL;
    py.PyErr_Fetch(&kind, &value, &tb);
    *refusal = 0;
    if (!kind) return strdup("unknown error (no Python exception was set)");
    py.PyErr_NormalizeException(&kind, &value, &tb);
    PyObject *flag = py.PyObject_GetAttrString(kind, "load_refusal");
    *refusal = flag && py.PyObject_IsTrue(flag) == 1;
    if (flag) py.Py_DecRef(flag);
    py.PyErr_Clear();
    char *text = NULL;
    PyObject *h = pyembed_helpers();
    PyObject *format = h ? py.PyDict_GetItemString(h, "exception_text") : NULL; /* borrowed */
    if (format) {
        PyObject *args[3] = {kind, value ? value : py.None, tb ? tb : py.None};
        PyObject *s = py.PyObject_Vectorcall(format, args, 3, NULL);
        const char *utf8 = s ? py.PyUnicode_AsUTF8AndSize(s, NULL) : NULL;
        if (utf8) text = strdup(utf8);
        if (s) py.Py_DecRef(s);
    }
    py.PyErr_Clear();
    if (!text) text = strdup("a Python exception that could not be formatted");
    py.Py_DecRef(kind);
    if (value) py.Py_DecRef(value);
    if (tb) py.Py_DecRef(tb);
    return text;
}
