/* An importable Python module of the shared library, so setuptools builds it beside the sources and
 * firmware_sim/kernels.py finds it by import; its functions are reached through ctypes. */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, .m_name = "_kernels",
    .m_doc = "The autopilot's compiled loop (C); see firmware_sim/c/kernels.h.", .m_size = -1,
};

PyMODINIT_FUNC PyInit__kernels(void) { return PyModule_Create(&module); }
