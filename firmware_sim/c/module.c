/* The compiled layer as an importable Python module (setuptools builds it beside the sources).
 *
 * Its functions are METH_FASTCALL: arrays travel as the integer addresses of float64 arrays
 * (kernels.pointer), numbers as Python floats or ints. A ctypes call cost microseconds of argument
 * conversion, more than the loop it ran, and the outer layer makes several per cycle. The Python
 * side keeps the arrays alive; kernels.py says what each function does (kernels.h in full). */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include "kernels.h"

static int arity(const char *name, Py_ssize_t given, Py_ssize_t wanted)
{
    if (given == wanted)
        return 1;
    PyErr_Format(PyExc_TypeError, "%s takes %zd arguments (%zd given)", name, wanted, given);
    return 0;
}

static double *array(PyObject *address) { return (double *)PyLong_AsVoidPtr(address); }
static double number(PyObject *value) { return PyFloat_AsDouble(value); }
static int flag(PyObject *value) { return PyObject_IsTrue(value); }

/* Every function: check the count, convert, and call only if no conversion failed. */
#define CONVERTED() (!PyErr_Occurred())

static PyObject *est_sample(PyObject *m, PyObject *const *a, Py_ssize_t n)
{
    if (!arity("est_sample", n, 5))
        return NULL;
    double *s = array(a[0]), *hist = array(a[1]), *params = array(a[2]), *sample = array(a[3]);
    double now_s = number(a[4]);
    if (!CONVERTED())
        return NULL;
    coop_est_sample(s, hist, params, sample, now_s);
    Py_RETURN_NONE;
}

static PyObject *est_truth(PyObject *m, PyObject *const *a, Py_ssize_t n)
{
    if (!arity("est_truth", n, 3))
        return NULL;
    double *s = array(a[0]), *truth = array(a[1]), *origin = array(a[2]);
    if (!CONVERTED())
        return NULL;
    coop_est_truth(s, truth, origin);
    Py_RETURN_NONE;
}

static PyObject *est_correct(PyObject *m, PyObject *const *a, Py_ssize_t n)
{
    if (!arity("est_correct", n, 6))
        return NULL;
    double *s = array(a[0]);
    long axis = PyLong_AsLong(a[1]);
    double innov_pos = number(a[2]), innov_vel = number(a[3]), r_pos = number(a[4]), r_vel = number(a[5]);
    if (!CONVERTED())
        return NULL;
    if (axis < 0 || axis > 2) {
        PyErr_SetString(PyExc_ValueError, "est_correct: axis must be 0, 1 or 2");
        return NULL;
    }
    coop_est_correct(s, (int)axis, innov_pos, innov_vel, r_pos, r_vel);
    Py_RETURN_NONE;
}

static PyObject *est_state_at(PyObject *m, PyObject *const *a, Py_ssize_t n)
{
    if (!arity("est_state_at", n, 4))
        return NULL;
    double *s = array(a[0]), *hist = array(a[1]), *pos_vel = array(a[3]);
    double t = number(a[2]);
    if (!CONVERTED())
        return NULL;
    coop_est_state_at(s, hist, t, pos_vel);
    Py_RETURN_NONE;
}

static PyObject *est_history_refresh(PyObject *m, PyObject *const *a, Py_ssize_t n)
{
    if (!arity("est_history_refresh", n, 2))
        return NULL;
    double *s = array(a[0]), *hist = array(a[1]);
    if (!CONVERTED())
        return NULL;
    coop_est_history_refresh(s, hist);
    Py_RETURN_NONE;
}

static PyObject *est_gps(PyObject *m, PyObject *const *a, Py_ssize_t n)
{
    if (!arity("est_gps", n, 14))
        return NULL;
    double *s = array(a[0]), *hist = array(a[1]), *innov_h = array(a[13]);
    double pn = number(a[2]), pe = number(a[3]), pd = number(a[4]);
    double vn = number(a[5]), ve = number(a[6]), vd = number(a[7]);
    double eph_m = number(a[8]), epv_m = number(a[9]), gate = number(a[10]), now_s = number(a[11]);
    int reset = flag(a[12]);
    if (!CONVERTED())
        return NULL;
    return PyBool_FromLong(coop_est_gps(s, hist, pn, pe, pd, vn, ve, vd, eph_m, epv_m, gate, now_s, reset, innov_h));
}

static PyObject *heli_begin_cycle(PyObject *m, PyObject *const *a, Py_ssize_t n)
{
    if (!arity("heli_begin_cycle", n, 3))
        return NULL;
    double *s = array(a[0]), *g = array(a[1]);
    double dt = number(a[2]);
    if (!CONVERTED())
        return NULL;
    return PyFloat_FromDouble(coop_heli_begin_cycle(s, g, dt));
}

static PyObject *heli_inner(PyObject *m, PyObject *const *a, Py_ssize_t n)
{
    if (!arity("heli_inner", n, 4))
        return NULL;
    double *s = array(a[0]), *g = array(a[1]), *est = array(a[2]);
    double dt = number(a[3]);
    if (!CONVERTED())
        return NULL;
    coop_heli_inner(s, g, est, dt);
    Py_RETURN_NONE;
}

static PyObject *heli_outer(PyObject *m, PyObject *const *a, Py_ssize_t n)
{
    if (!arity("heli_outer", n, 6))
        return NULL;
    double *o = array(a[0]), *s = array(a[1]), *og = array(a[2]), *est = array(a[3]), *sp = array(a[4]);
    double dt = number(a[5]);
    if (!CONVERTED())
        return NULL;
    coop_heli_outer(o, s, og, est, sp, dt);
    Py_RETURN_NONE;
}

static PyObject *rover_control(PyObject *m, PyObject *const *a, Py_ssize_t n)
{
    if (!arity("rover_control", n, 6))
        return NULL;
    double *s = array(a[0]), *g = array(a[1]), *est = array(a[2]), *sp = array(a[3]), *out = array(a[5]);
    double dt = number(a[4]);
    if (!CONVERTED())
        return NULL;
    coop_rover_control(s, g, est, sp, dt, out);
    Py_RETURN_NONE;
}

static PyObject *run_cycles(PyObject *m, PyObject *const *a, Py_ssize_t n)
{
    if (!arity("run_cycles", n, 5))
        return NULL;
    const coop_cycles *cycles = PyLong_AsVoidPtr(a[0]);
    long long first_us = PyLong_AsLongLong(a[1]);
    long count = PyLong_AsLong(a[2]);
    int active = flag(a[3]), begun = flag(a[4]);
    if (!CONVERTED())
        return NULL;
    if (cycles == NULL || count < 0 || count > 1L << 30) {
        PyErr_SetString(PyExc_ValueError, "run_cycles: no cycles structure, or a count out of range");
        return NULL;
    }
    coop_run_cycles(cycles, (int64_t)first_us, (int)count, active, begun);
    Py_RETURN_NONE;
}

#define FAST(name) {#name, (PyCFunction)(void (*)(void))name, METH_FASTCALL, NULL}

static PyMethodDef functions[] = {
    FAST(est_sample), FAST(est_truth), FAST(est_correct), FAST(est_state_at), FAST(est_history_refresh),
    FAST(est_gps), FAST(heli_begin_cycle), FAST(heli_inner), FAST(heli_outer), FAST(rover_control),
    FAST(run_cycles), {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, .m_name = "_kernels",
    .m_doc = "The autopilot's compiled layer (C); see firmware_sim/c/kernels.h and firmware_sim/kernels.py.",
    .m_size = -1, .m_methods = functions,
};

PyMODINIT_FUNC PyInit__kernels(void) { return PyModule_Create(&module); }
