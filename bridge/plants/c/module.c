/* An importable Python module of the shared library, so setuptools builds it beside the sources and
 * bridge/plants/clib.py finds it by import; its functions are reached through ctypes. */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, .m_name = "_plantlib",
    .m_doc = "The plant library (C); see bridge/plants/c/plantlib.h.", .m_size = -1,
};

PyMODINIT_FUNC PyInit__plantlib(void) { return PyModule_Create(&module); }
