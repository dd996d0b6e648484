/* The CPython API this library uses, reached through dlsym: the library never links
 * libpython, so it loads in any process, and one binary runs with any CPython 3.11+ (only
 * functions of the stable ABI are used). docs/fmus.md says how Python is found.
 */
#ifndef BALLSCREW_PYEMBED_H
#define BALLSCREW_PYEMBED_H

#include <stddef.h>
#include <sys/types.h>
#include <wchar.h>

typedef struct _object PyObject;
typedef ssize_t Py_ssize_t;
typedef int PyGILState_STATE;
typedef struct _ts PyThreadState;

/* X(return type, name, parameters): every function used, resolved once per process */
#define PYEMBED_FUNCTIONS(X) \
    X(int, Py_IsInitialized, (void)) \
    X(void, Py_InitializeEx, (int)) \
    X(void, Py_SetProgramName, (const wchar_t *)) \
    X(wchar_t *, Py_DecodeLocale, (const char *, size_t *)) \
    X(PyThreadState *, PyEval_SaveThread, (void)) \
    X(PyGILState_STATE, PyGILState_Ensure, (void)) \
    X(void, PyGILState_Release, (PyGILState_STATE)) \
    X(void, Py_IncRef, (PyObject *)) \
    X(void, Py_DecRef, (PyObject *)) \
    X(PyObject *, PyImport_ImportModule, (const char *)) \
    X(PyObject *, PyObject_GetAttrString, (PyObject *, const char *)) \
    X(PyObject *, PyObject_Call, (PyObject *, PyObject *, PyObject *)) \
    X(PyObject *, PyObject_Vectorcall, (PyObject *, PyObject *const *, size_t, PyObject *)) \
    X(PyObject *, PyTuple_New, (Py_ssize_t)) \
    X(int, PyTuple_SetItem, (PyObject *, Py_ssize_t, PyObject *)) \
    X(PyObject *, PyList_GetItem, (PyObject *, Py_ssize_t)) \
    X(Py_ssize_t, PyList_Size, (PyObject *)) \
    X(int, PyList_SetSlice, (PyObject *, Py_ssize_t, Py_ssize_t, PyObject *)) \
    X(PyObject *, PySequence_GetItem, (PyObject *, Py_ssize_t)) \
    X(Py_ssize_t, PySequence_Size, (PyObject *)) \
    X(PyObject *, PyFloat_FromDouble, (double)) \
    X(double, PyFloat_AsDouble, (PyObject *)) \
    X(PyObject *, PyLong_FromLongLong, (long long)) \
    X(long long, PyLong_AsLongLong, (PyObject *)) \
    X(PyObject *, PyBool_FromLong, (long)) \
    X(int, PyObject_IsTrue, (PyObject *)) \
    X(PyObject *, PyUnicode_FromString, (const char *)) \
    X(const char *, PyUnicode_AsUTF8AndSize, (PyObject *, Py_ssize_t *)) \
    X(PyObject *, PyBytes_FromStringAndSize, (const char *, Py_ssize_t)) \
    X(int, PyBytes_AsStringAndSize, (PyObject *, char **, Py_ssize_t *)) \
    X(PyObject *, PyErr_Occurred, (void)) \
    X(void, PyErr_Fetch, (PyObject **, PyObject **, PyObject **)) \
    X(void, PyErr_NormalizeException, (PyObject **, PyObject **, PyObject **)) \
    X(void, PyErr_Clear, (void)) \
    X(PyObject *, PyDict_New, (void)) \
    X(int, PyDict_SetItemString, (PyObject *, const char *, PyObject *)) \
    X(PyObject *, PyDict_GetItemString, (PyObject *, const char *))

#define PYEMBED_DECLARE(ret, name, params) ret (*name) params;
typedef struct {
    PYEMBED_FUNCTIONS(PYEMBED_DECLARE)
    PyObject *None, *True, *False;
} PyApi;
#undef PYEMBED_DECLARE

extern PyApi py;

/* Make the interpreter usable from this library (once per process; thread-safe):
 * the process's own Python if it has one, else a CPython found as
 * docs/fmus.md says, initialized here and never finalized. ``resources`` is
 * the FMU's resources folder (for its python_runtime.txt). Returns 0, or -1 with a
 * message in ``why``. */
int pyembed_ready(const char *resources, char *why, size_t why_size);

/* The native layer's Python helpers (fmus/native/helpers.py, compiled in): a dict of
 * functions, made at the first call after pyembed_ready, with the GIL held. */
PyObject *pyembed_helpers(void);

/* The pending Python exception as text (and cleared): for an exception that names
 * itself a refusal to load (``load_refusal = True`` on its class; ``*refusal`` set) its
 * message only, otherwise the traceback. The caller frees the result. GIL held. */
char *pyembed_exception_text(int *refusal);

#endif
