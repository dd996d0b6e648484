/* One FMU instance around a pythonfmu slave object, whichever FMI version calls it.
 *
 * fmi2.c and fmi3.c are thin front ends over these functions; the versions differ in
 * a SlaveNames table (the slave's base class and method names) and in how they
 * report to the host (an EmitFn). Statuses use FMI's numbering, equal in 2.0 and 3.0:
 * 0 OK, 1 Warning, 2 Discard, 3 Error, 4 Fatal.
 *
 * Every call takes the GIL, calls one bound method fetched at instantiation, converts
 * the values, and drains the slave's log queue only when it holds something. A call's
 * status is the worse of its own and of the messages the slave logged during it: a
 * setter that logs an error (a fixed parameter after initialization, a NaN input)
 * returns Error. An exception out of the slave is logged with its traceback and
 * returns Error; where the slave object is gone (a failed reset) every call is Fatal.
 */
#ifndef BALLSCREW_SLAVE_H
#define BALLSCREW_SLAVE_H

#include <stddef.h>

#include "pyembed.h"

enum { ST_OK, ST_WARNING, ST_DISCARD, ST_ERROR, ST_FATAL };

typedef enum {
    M_SETUP, M_ENTER_INIT, M_EXIT_INIT, M_DO_STEP, M_TERMINATE,
    M_GET_REAL, M_GET_INT, M_GET_INT64, M_GET_BOOL, M_GET_STRING,
    M_SET_REAL, M_SET_INT, M_SET_INT64, M_SET_BOOL, M_SET_STRING,
    M_GET_STATE, M_SET_STATE, M_TO_BYTES, M_FROM_BYTES,
    M_COUNT
} Method;

/* How values are laid out in the host's arrays */
typedef enum { V_DOUBLE, V_INT32, V_INT64, V_INT_BOOL, V_BYTE_BOOL, V_STRING } ValueKind;

typedef struct {
    int version;                  /* 2 or 3 */
    const char *base_class;       /* the pythonfmu base class: "Fmi2Slave" or "Fmi3Slave" */
    const char *function_prefix;  /* for messages: "fmi2" or "fmi3" */
    int printf_messages;          /* the logger takes a printf format (FMI 2.0): "%" doubled in ours */
    const char *methods[M_COUNT]; /* the slave's method names (NULL: none in this version) */
} SlaveNames;

/* Report one message to the host (status, category or NULL, text). */
typedef void (*EmitFn)(void *host, const char *instance, int status, const char *category, const char *text);

typedef struct Slave Slave;

/* The FMU state handed to the host: the slave's state object, and its bytes once asked for. */
typedef struct {
    unsigned magic;
    PyObject *state;
    PyObject *bytes;
} FmuState;

Slave *slave_create(const SlaveNames *names, const char *instance, const char *resources, const char *token,
                    int visible, int logging_on, EmitFn emit, void *host);
void slave_free(Slave *s);
void slave_set_logging(Slave *s, int logging_on, size_t n, const char *const categories[]);
/* a message from the front end itself (a refused call), reported like the slave's */
int slave_log(Slave *s, int status, const char *function, const char *format, ...);

int slave_call(Slave *s, Method m, PyObject *const *args, size_t n); /* args: new references, consumed */
int slave_setup(Slave *s, double start, int has_stop, double stop, int has_tolerance, double tolerance,
                int with_stop_and_tolerance);
int slave_do_step(Slave *s, double t, double h, int *terminate);
int slave_reset(Slave *s);
int slave_get(Slave *s, Method m, const unsigned *vr, size_t n, void *values, ValueKind kind);
int slave_set(Slave *s, Method m, const unsigned *vr, size_t n, const void *values, ValueKind kind);

int slave_get_state(Slave *s, FmuState **state);
int slave_set_state(Slave *s, const FmuState *state);
int slave_free_state(Slave *s, FmuState **state);
int slave_state_size(Slave *s, FmuState *state, size_t *size);
int slave_serialize(Slave *s, FmuState *state, char *bytes, size_t size);
int slave_deserialize(Slave *s, const char *bytes, size_t size, FmuState **state);

#endif
