/* One FMU instance around a pythonfmu slave object (see slave.h). */
#include "slave.h"

#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define STATE_MAGIC 0x5354u
#define VR_CACHE 32     /* distinct value-reference arrays kept as Python tuples, per instance */
#define VR_CACHE_MAX 256 /* longer arrays get a tuple per call */

typedef struct {
    size_t n;
    unsigned *vr;
    PyObject *tuple;
} VrEntry;

struct Slave {
    const SlaveNames *names;
    char *instance;
    PyObject *cls, *kwargs, *obj, *queue;
    PyObject *method[M_COUNT];
    PyObject *strings; /* the values of the last get of strings (kept alive for the host) */
    VrEntry cache[VR_CACHE];
    unsigned next_entry;
    EmitFn emit;
    void *host;
    int logging_on;
    size_t n_categories;
    char **categories;
    int lost; /* the slave object is gone (a failed reset): every call is Fatal */
};

static int worse(int a, int b) { return a > b ? a : b; }

/* ---- logging ---------------------------------------------------------------------- */
static int category_on(const Slave *s, const char *category) {
    if (!s->logging_on) return 0;
    if (s->n_categories == 0) return 1;
    for (size_t i = 0; i < s->n_categories; i++)
        if (category && strcmp(s->categories[i], category) == 0) return 1;
    return 0;
}

/* Warnings and worse always reach the host; other messages when debug logging is on. */
static void report(Slave *s, int status, const char *category, const char *text) {
    if (s->emit && (status >= ST_WARNING || category_on(s, category)))
        s->emit(s->host, s->instance, status, category, text);
}

static const char *status_category(int status) {
    static const char *names[] = {"logAll", "logStatusWarning", "logStatusDiscard", "logStatusError",
                                  "logStatusFatal"};
    return names[status >= 0 && status <= ST_FATAL ? status : 0];
}

int slave_log(Slave *s, int status, const char *function, const char *format, ...) {
    char text[2048];
    int used = snprintf(text, sizeof text, "%s: %s%s: ", s->instance, s->names->function_prefix, function);
    va_list ap;
    va_start(ap, format);
    vsnprintf(text + used, sizeof text - (size_t)used, format, ap);
    va_end(ap);
    if (s->names->printf_messages) { /* our text goes out as a printf format: double its "%" */
        char escaped[sizeof text * 2], *q = escaped;
        for (const char *p = text; *p; p++) {
            if (*p == '%') *q++ = '%';
            *q++ = *p;
        }
        *q = '\0';
        report(s, status, status_category(status), escaped);
        return status;
    }
    report(s, status, status_category(status), text);
    return status;
}

static const char *utf8_attr(PyObject *o, const char *name, PyObject **keep) {
    *keep = py.PyObject_GetAttrString(o, name);
    if (!*keep) {
        py.PyErr_Clear();
        return NULL;
    }
    if (*keep == py.None) return NULL;
    const char *text = py.PyUnicode_AsUTF8AndSize(*keep, NULL);
    if (!text) py.PyErr_Clear();
    return text;
}

/* The messages the slave queued (pythonfmu's LogMsg: status, category, msg); their worst status. */
static int drain(Slave *s) {
    if (!s->queue) return ST_OK;
    Py_ssize_t n = py.PyList_Size(s->queue);
    if (n <= 0) {
        if (n < 0) py.PyErr_Clear();
        return ST_OK;
    }
    int worst = ST_OK;
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *msg = py.PyList_GetItem(s->queue, i); /* borrowed */
        PyObject *status_obj = msg ? py.PyObject_GetAttrString(msg, "status") : NULL;
        long long status = status_obj ? py.PyLong_AsLongLong(status_obj) : ST_ERROR;
        if (status_obj) py.Py_DecRef(status_obj);
        if (py.PyErr_Occurred()) py.PyErr_Clear();
        if (status < ST_OK || status > ST_FATAL) status = ST_ERROR;
        PyObject *category_obj = NULL, *text_obj = NULL;
        const char *category = msg ? utf8_attr(msg, "category", &category_obj) : NULL;
        const char *text = msg ? utf8_attr(msg, "msg", &text_obj) : NULL;
        report(s, (int)status, category, text ? text : "(a message that is not text)");
        if (category_obj) py.Py_DecRef(category_obj);
        if (text_obj) py.Py_DecRef(text_obj);
        worst = worse(worst, (int)status);
    }
    if (py.PyList_SetSlice(s->queue, 0, n, NULL) != 0) py.PyErr_Clear();
    return worst;
}

/* The pending exception, logged with its traceback; returns ``status``. */
static int exception(Slave *s, const char *where, int status) {
    int refusal;
    char *text = pyembed_exception_text(&refusal);
    char head[256] = "";
    if (!refusal) /* a refusal to load says what and why itself */
        snprintf(head, sizeof head, "%s: %s raised an exception:\n", s->instance, where);
    size_t size = strlen(head) + strlen(text) + 1;
    char *message = malloc(size);
    if (message) {
        snprintf(message, size, "%s%s", head, text);
        report(s, status, status_category(status), message);
        free(message);
    }
    free(text);
    return status;
}

/* ---- binding a slave object ----------------------------------------------------- */
static void unbind(Slave *s) {
    for (int m = 0; m < M_COUNT; m++) {
        if (s->method[m]) py.Py_DecRef(s->method[m]);
        s->method[m] = NULL;
    }
    if (s->queue) py.Py_DecRef(s->queue);
    if (s->obj) py.Py_DecRef(s->obj);
    s->queue = s->obj = NULL;
}

/* Make a slave object from the class (the constructor's kwargs kept), fetch its methods once. */
static int bind(Slave *s) {
    PyObject *none = py.PyTuple_New(0);
    PyObject *obj = none ? py.PyObject_Call(s->cls, none, s->kwargs) : NULL;
    if (none) py.Py_DecRef(none);
    if (!obj) return -1;
    unbind(s);
    s->obj = obj;
    s->queue = py.PyObject_GetAttrString(obj, "log_queue");
    if (!s->queue) py.PyErr_Clear();
    for (int m = 0; m < M_COUNT; m++) {
        const char *name = s->names->methods[m];
        s->method[m] = name ? py.PyObject_GetAttrString(obj, name) : NULL;
        if (!s->method[m]) py.PyErr_Clear();
    }
    return 0;
}

static char *slave_module(const char *resources) {
    char path[4096], line[1024];
    snprintf(path, sizeof path, "%s/slavemodule.txt", resources);
    FILE *f = fopen(path, "r");
    if (!f) return NULL;
    char *name = fgets(line, sizeof line, f) ? strdup(line) : NULL;
    fclose(f);
    if (name) name[strcspn(name, "\r\n")] = '\0';
    return name;
}

static int set_kwarg(PyObject *kwargs, const char *key, PyObject *value) {
    int status = value ? py.PyDict_SetItemString(kwargs, key, value) : -1;
    if (value) py.Py_DecRef(value);
    return status;
}

/* The slave class, found as pythonfmu finds it (helpers.py), and its constructor's kwargs. */
static int find_class(Slave *s, const char *resources, const char *token, int visible) {
    PyObject *h = pyembed_helpers();
    if (!h) return -1;
    PyObject *add_path = py.PyDict_GetItemString(h, "add_path"), *find = py.PyDict_GetItemString(h, "find_class");
    char *module = slave_module(resources);
    if (!module) {
        slave_log(s, ST_FATAL, "Instantiate", "no slavemodule.txt in the resources folder %s", resources);
        return -2;
    }
    PyObject *folder = py.PyUnicode_FromString(resources);
    PyObject *r = folder ? py.PyObject_Vectorcall(add_path, &folder, 1, NULL) : NULL;
    if (r) py.Py_DecRef(r);
    PyObject *args[2] = {py.PyUnicode_FromString(module), py.PyUnicode_FromString(s->names->base_class)};
    free(module);
    s->cls = r && args[0] && args[1] ? py.PyObject_Vectorcall(find, args, 2, NULL) : NULL;
    for (int i = 0; i < 2; i++)
        if (args[i]) py.Py_DecRef(args[i]);
    s->kwargs = s->cls ? py.PyDict_New() : NULL;
    int status = s->kwargs ? 0 : -1;
    if (status == 0) {
        status |= set_kwarg(s->kwargs, "instance_name", py.PyUnicode_FromString(s->instance));
        status |= set_kwarg(s->kwargs, "resources", folder);
        folder = NULL;
        status |= set_kwarg(s->kwargs, "visible", py.PyBool_FromLong(visible));
        status |= set_kwarg(s->kwargs, "fmi_token", py.PyUnicode_FromString(token ? token : ""));
        status |= set_kwarg(s->kwargs, "fmi_layer", py.PyUnicode_FromString("ballscrew-native"));
    }
    if (folder) py.Py_DecRef(folder);
    return status ? -1 : 0;
}

Slave *slave_create(const SlaveNames *names, const char *instance, const char *resources, const char *token,
                    int visible, int logging_on, EmitFn emit, void *host) {
    Slave *s = calloc(1, sizeof *s);
    if (!s) return NULL;
    s->names = names;
    s->instance = strdup(instance ? instance : "");
    s->emit = emit;
    s->host = host;
    s->logging_on = logging_on;
    char why[4096];
    if (pyembed_ready(resources, why, sizeof why) != 0) {
        slave_log(s, ST_FATAL, "Instantiate", "cannot run the FMU's Python code: %s", why);
        slave_free(s);
        return NULL;
    }
    PyGILState_STATE gil = py.PyGILState_Ensure();
    int found = find_class(s, resources, token, visible);
    int ok = found == 0 && bind(s) == 0;
    if (!ok && found != -2) {
        char where[64];
        snprintf(where, sizeof where, "%s", names->version == 2 ? "fmi2Instantiate" : "fmi3InstantiateCoSimulation");
        exception(s, where, ST_FATAL);
    }
    if (ok) drain(s); /* what the constructor logged (warnings) */
    py.PyGILState_Release(gil);
    if (!ok) {
        slave_free(s);
        return NULL;
    }
    return s;
}

void slave_free(Slave *s) {
    if (!s) return;
    if (s->cls || s->obj || s->kwargs) {
        PyGILState_STATE gil = py.PyGILState_Ensure();
        unbind(s);
        for (int i = 0; i < VR_CACHE; i++)
            if (s->cache[i].tuple) py.Py_DecRef(s->cache[i].tuple);
        if (s->strings) py.Py_DecRef(s->strings);
        if (s->kwargs) py.Py_DecRef(s->kwargs);
        if (s->cls) py.Py_DecRef(s->cls);
        py.PyGILState_Release(gil);
    }
    for (int i = 0; i < VR_CACHE; i++) free(s->cache[i].vr);
    for (size_t i = 0; i < s->n_categories; i++) free(s->categories[i]);
    free(s->categories);
    free(s->instance);
    free(s);
}

void slave_set_logging(Slave *s, int logging_on, size_t n, const char *const categories[]) {
    for (size_t i = 0; i < s->n_categories; i++) free(s->categories[i]);
    free(s->categories);
    s->categories = n ? calloc(n, sizeof *s->categories) : NULL;
    s->n_categories = s->categories ? n : 0;
    for (size_t i = 0; i < s->n_categories; i++) s->categories[i] = strdup(categories[i] ? categories[i] : "");
    s->logging_on = logging_on;
}

/* ---- calls ------------------------------------------------------------------------ */
static int missing(Slave *s, Method m) {
    if (s->lost) return slave_log(s, ST_FATAL, "call", "the instance was lost after an earlier fatal error");
    if (s->method[m]) return 0;
    return slave_log(s, ST_ERROR, "call", "the slave has no method %s", s->names->methods[m] ? s->names->methods[m] : "for this");
}

/* method(*args) with the GIL held; the result (new reference) or NULL with the status logged */
static PyObject *invoke(Slave *s, Method m, PyObject *const *args, size_t n, int *status) {
    PyObject *result = py.PyObject_Vectorcall(s->method[m], args, n, NULL);
    if (!result) *status = exception(s, s->names->methods[m], ST_ERROR);
    return result;
}

int slave_call(Slave *s, Method m, PyObject *const *args, size_t n) {
    PyGILState_STATE gil = py.PyGILState_Ensure();
    int status = missing(s, m);
    if (status == 0) {
        PyObject *r = invoke(s, m, args, n, &status);
        if (r) py.Py_DecRef(r);
    }
    for (size_t i = 0; i < n; i++)
        if (args[i]) py.Py_DecRef(args[i]);
    status = worse(status, drain(s));
    py.PyGILState_Release(gil);
    return status;
}

int slave_setup(Slave *s, double start, int has_stop, double stop, int has_tolerance, double tolerance,
                int with_stop_and_tolerance) {
    PyGILState_STATE gil = py.PyGILState_Ensure();
    PyObject *args[3] = {py.PyFloat_FromDouble(start), NULL, NULL};
    size_t n = 1;
    if (with_stop_and_tolerance) {
        args[1] = has_stop ? py.PyFloat_FromDouble(stop) : (py.Py_IncRef(py.None), py.None);
        args[2] = has_tolerance ? py.PyFloat_FromDouble(tolerance) : (py.Py_IncRef(py.None), py.None);
        n = 3;
    }
    py.PyGILState_Release(gil);
    return slave_call(s, M_SETUP, args, n);
}

int slave_do_step(Slave *s, double t, double h, int *terminate) {
    PyGILState_STATE gil = py.PyGILState_Ensure();
    int status = missing(s, M_DO_STEP);
    if (terminate) *terminate = 0;
    if (status == 0) {
        PyObject *args[2] = {py.PyFloat_FromDouble(t), py.PyFloat_FromDouble(h)};
        PyObject *r = invoke(s, M_DO_STEP, args, 2, &status);
        py.Py_DecRef(args[0]);
        py.Py_DecRef(args[1]);
        if (r == py.True || r == py.False) {
            status = r == py.True ? ST_OK : ST_DISCARD; /* pythonfmu: False is Discard */
            py.Py_DecRef(r);
        } else if (r) {
            PyObject *own = py.PyObject_GetAttrString(r, "status"); /* pythonfmu3's Fmi3StepResult */
            if (own) {
                long long st = py.PyLong_AsLongLong(own);
                status = (st >= ST_OK && st <= ST_FATAL) ? (int)st : ST_ERROR;
                py.Py_DecRef(own);
                PyObject *stop = py.PyObject_GetAttrString(r, "terminateSimulation");
                if (stop && terminate) *terminate = py.PyObject_IsTrue(stop) == 1;
                if (stop) py.Py_DecRef(stop);
            } else {
                status = py.PyObject_IsTrue(r) == 1 ? ST_OK : ST_DISCARD; /* pythonfmu: False is Discard */
            }
            py.PyErr_Clear();
            py.Py_DecRef(r);
        }
    }
    status = worse(status, drain(s));
    py.PyGILState_Release(gil);
    return status;
}

int slave_reset(Slave *s) {
    PyGILState_STATE gil = py.PyGILState_Ensure();
    int status = ST_OK;
    if (s->lost) status = slave_log(s, ST_FATAL, "Reset", "the instance was lost after an earlier fatal error");
    else if (bind(s) != 0) {
        status = exception(s, "making a new slave object at reset", ST_FATAL);
        unbind(s);
        s->lost = 1;
    } else {
        status = drain(s);
    }
    py.PyGILState_Release(gil);
    return status;
}

/* ---- values ---------------------------------------------------------------------- */
/* The value references as a Python tuple: one made per distinct array, kept (new reference). */
static PyObject *vr_tuple(Slave *s, const unsigned *vr, size_t n) {
    for (int i = 0; i < VR_CACHE; i++) {
        VrEntry *e = &s->cache[i];
        if (e->tuple && e->n == n && memcmp(e->vr, vr, n * sizeof *vr) == 0) {
            py.Py_IncRef(e->tuple);
            return e->tuple;
        }
    }
    PyObject *t = py.PyTuple_New((Py_ssize_t)n);
    for (size_t i = 0; t && i < n; i++) {
        PyObject *item = py.PyLong_FromLongLong(vr[i]);
        if (!item || py.PyTuple_SetItem(t, (Py_ssize_t)i, item) != 0) {
            py.Py_DecRef(t);
            return NULL;
        }
    }
    if (!t || n > VR_CACHE_MAX) return t;
    VrEntry *e = &s->cache[s->next_entry++ % VR_CACHE];
    unsigned *copy = malloc(n ? n * sizeof *vr : 1);
    if (!copy) return t;
    if (e->tuple) py.Py_DecRef(e->tuple);
    free(e->vr);
    memcpy(copy, vr, n * sizeof *vr);
    e->vr = copy;
    e->n = n;
    e->tuple = t;
    py.Py_IncRef(t);
    return t;
}

static PyObject *to_python(const void *values, size_t i, ValueKind kind) {
    switch (kind) {
    case V_DOUBLE: return py.PyFloat_FromDouble(((const double *)values)[i]);
    case V_INT32: return py.PyLong_FromLongLong(((const int32_t *)values)[i]);
    case V_INT64: return py.PyLong_FromLongLong(((const int64_t *)values)[i]);
    case V_INT_BOOL: return py.PyBool_FromLong(((const int *)values)[i] != 0);
    case V_BYTE_BOOL: return py.PyBool_FromLong(((const unsigned char *)values)[i] != 0);
    case V_STRING: {
        const char *text = ((const char *const *)values)[i];
        return py.PyUnicode_FromString(text ? text : "");
    }
    }
    return NULL;
}

/* item -> values[i]; 0, or -1 with a Python exception set */
static int from_python(Slave *s, PyObject *item, void *values, size_t i, ValueKind kind) {
    long long v;
    switch (kind) {
    case V_DOUBLE:
        ((double *)values)[i] = py.PyFloat_AsDouble(item);
        return py.PyErr_Occurred() ? -1 : 0;
    case V_INT32:
        v = py.PyLong_AsLongLong(item);
        if (py.PyErr_Occurred()) return -1;
        ((int32_t *)values)[i] = (int32_t)v;
        return v == (int32_t)v ? 0 : 1;
    case V_INT64:
        ((int64_t *)values)[i] = py.PyLong_AsLongLong(item);
        return py.PyErr_Occurred() ? -1 : 0;
    case V_INT_BOOL:
    case V_BYTE_BOOL:
        v = py.PyObject_IsTrue(item);
        if (v < 0) return -1;
        if (kind == V_INT_BOOL) ((int *)values)[i] = (int)v;
        else ((unsigned char *)values)[i] = (unsigned char)v;
        return 0;
    case V_STRING: {
        const char *text = py.PyUnicode_AsUTF8AndSize(item, NULL); /* valid while s->strings holds item */
        ((const char **)values)[i] = text;
        return text ? 0 : -1;
    }
    }
    (void)s;
    return -1;
}

static int unpack(Slave *s, Method m, PyObject *result, size_t n, void *values, ValueKind kind) {
    Py_ssize_t got = py.PyList_Size(result);
    int is_list = got >= 0;
    if (!is_list) {
        py.PyErr_Clear();
        got = py.PySequence_Size(result);
        if (got < 0) return exception(s, s->names->methods[m], ST_ERROR);
    }
    if ((size_t)got != n)
        return slave_log(s, ST_ERROR, s->names->methods[m], "returned %zd values for %zu value references", got, n);
    for (size_t i = 0; i < n; i++) {
        PyObject *item = is_list ? py.PyList_GetItem(result, (Py_ssize_t)i) : py.PySequence_GetItem(result, (Py_ssize_t)i);
        int bad = item ? from_python(s, item, values, i, kind) : -1;
        if (!is_list && item) py.Py_DecRef(item);
        if (bad < 0) return exception(s, s->names->methods[m], ST_ERROR);
        if (bad > 0) return slave_log(s, ST_ERROR, s->names->methods[m], "value %zu does not fit a 32-bit integer", i);
    }
    if (kind == V_STRING) { /* the texts live as long as the result: until the next get of strings */
        if (s->strings) py.Py_DecRef(s->strings);
        py.Py_IncRef(result);
        s->strings = result;
    }
    return ST_OK;
}

int slave_get(Slave *s, Method m, const unsigned *vr, size_t n, void *values, ValueKind kind) {
    if (n == 0) return ST_OK;
    PyGILState_STATE gil = py.PyGILState_Ensure();
    int status = missing(s, m);
    if (status == 0) {
        PyObject *vrs = vr_tuple(s, vr, n);
        PyObject *r = vrs ? invoke(s, m, &vrs, 1, &status) : NULL;
        if (!vrs) status = exception(s, s->names->methods[m], ST_ERROR);
        if (r) {
            status = unpack(s, m, r, n, values, kind);
            py.Py_DecRef(r);
        }
        if (vrs) py.Py_DecRef(vrs);
    }
    status = worse(status, drain(s));
    py.PyGILState_Release(gil);
    return status;
}

int slave_set(Slave *s, Method m, const unsigned *vr, size_t n, const void *values, ValueKind kind) {
    if (n == 0) return ST_OK;
    PyGILState_STATE gil = py.PyGILState_Ensure();
    int status = missing(s, m);
    if (status == 0) {
        PyObject *args[2] = {vr_tuple(s, vr, n), py.PyTuple_New((Py_ssize_t)n)};
        for (size_t i = 0; args[1] && i < n; i++) {
            PyObject *item = to_python(values, i, kind);
            if (!item || py.PyTuple_SetItem(args[1], (Py_ssize_t)i, item) != 0) {
                py.Py_DecRef(args[1]);
                args[1] = NULL;
            }
        }
        PyObject *r = args[0] && args[1] ? invoke(s, m, args, 2, &status) : NULL;
        if (!args[0] || !args[1]) status = exception(s, s->names->methods[m], ST_ERROR);
        if (r) py.Py_DecRef(r);
        for (int i = 0; i < 2; i++)
            if (args[i]) py.Py_DecRef(args[i]);
    }
    status = worse(status, drain(s));
    py.PyGILState_Release(gil);
    return status;
}

/* ---- FMU state ------------------------------------------------------------------ */
static int valid_state(Slave *s, const FmuState *state, const char *function) {
    if (state && state->magic == STATE_MAGIC) return 1;
    slave_log(s, ST_ERROR, function, "not an FMU state of this library (NULL, freed, or another FMU's)");
    return 0;
}

int slave_get_state(Slave *s, FmuState **state) {
    PyGILState_STATE gil = py.PyGILState_Ensure();
    int status = missing(s, M_GET_STATE);
    PyObject *r = status == 0 ? invoke(s, M_GET_STATE, NULL, 0, &status) : NULL;
    if (r) {
        FmuState *st = *state;
        if (st && st->magic == STATE_MAGIC) { /* the standard: a state given back is overwritten */
            py.Py_DecRef(st->state);
            if (st->bytes) py.Py_DecRef(st->bytes);
        } else {
            st = calloc(1, sizeof *st);
        }
        if (st) {
            st->magic = STATE_MAGIC;
            st->state = r;
            st->bytes = NULL;
            *state = st;
        } else {
            py.Py_DecRef(r);
            status = slave_log(s, ST_ERROR, "GetFMUstate", "out of memory");
        }
    }
    status = worse(status, drain(s));
    py.PyGILState_Release(gil);
    return status;
}

int slave_set_state(Slave *s, const FmuState *state) {
    if (!valid_state(s, state, "SetFMUstate")) return ST_ERROR;
    py.Py_IncRef(state->state); /* consumed by slave_call */
    PyObject *args[1] = {state->state};
    return slave_call(s, M_SET_STATE, args, 1);
}

int slave_free_state(Slave *s, FmuState **state) {
    if (!state || !*state) return ST_OK; /* the standard: freeing NULL is a no-op */
    if (!valid_state(s, *state, "FreeFMUstate")) return ST_ERROR;
    PyGILState_STATE gil = py.PyGILState_Ensure();
    py.Py_DecRef((*state)->state);
    if ((*state)->bytes) py.Py_DecRef((*state)->bytes);
    py.PyGILState_Release(gil);
    (*state)->magic = 0;
    free(*state);
    *state = NULL;
    return ST_OK;
}

static int state_bytes(Slave *s, FmuState *state) {
    if (state->bytes) return ST_OK;
    int status = missing(s, M_TO_BYTES);
    PyObject *arg = state->state;
    PyObject *r = status == 0 ? invoke(s, M_TO_BYTES, &arg, 1, &status) : NULL;
    char *data;
    Py_ssize_t size;
    if (r && py.PyBytes_AsStringAndSize(r, &data, &size) != 0) {
        py.Py_DecRef(r);
        r = NULL;
        status = exception(s, s->names->methods[M_TO_BYTES], ST_ERROR);
    }
    state->bytes = r;
    return status;
}

int slave_state_size(Slave *s, FmuState *state, size_t *size) {
    if (!valid_state(s, state, "SerializedFMUstateSize")) return ST_ERROR;
    PyGILState_STATE gil = py.PyGILState_Ensure();
    int status = state_bytes(s, state);
    char *data;
    Py_ssize_t n = 0;
    if (state->bytes) py.PyBytes_AsStringAndSize(state->bytes, &data, &n);
    *size = (size_t)n;
    status = worse(status, drain(s));
    py.PyGILState_Release(gil);
    return status;
}

int slave_serialize(Slave *s, FmuState *state, char *bytes, size_t size) {
    if (!valid_state(s, state, "SerializeFMUstate")) return ST_ERROR;
    PyGILState_STATE gil = py.PyGILState_Ensure();
    int status = state_bytes(s, state);
    char *data;
    Py_ssize_t n = 0;
    if (state->bytes) py.PyBytes_AsStringAndSize(state->bytes, &data, &n);
    if (state->bytes && (size_t)n > size)
        status = slave_log(s, ST_ERROR, "SerializeFMUstate", "the buffer has %zu bytes; the state needs %zd", size, n);
    else if (state->bytes)
        memcpy(bytes, data, (size_t)n);
    status = worse(status, drain(s));
    py.PyGILState_Release(gil);
    return status;
}

int slave_deserialize(Slave *s, const char *bytes, size_t size, FmuState **state) {
    PyGILState_STATE gil = py.PyGILState_Ensure();
    int status = missing(s, M_FROM_BYTES);
    PyObject *arg = status == 0 ? py.PyBytes_FromStringAndSize(bytes, (Py_ssize_t)size) : NULL;
    PyObject *r = arg ? invoke(s, M_FROM_BYTES, &arg, 1, &status) : NULL;
    if (arg) py.Py_DecRef(arg);
    if (r) {
        FmuState *st = calloc(1, sizeof *st);
        if (st) {
            st->magic = STATE_MAGIC;
            st->state = r;
            *state = st;
        } else {
            py.Py_DecRef(r);
            status = slave_log(s, ST_ERROR, "DeSerializeFMUstate", "out of memory");
        }
    }
    status = worse(status, drain(s));
    py.PyGILState_Release(gil);
    return status;
}
