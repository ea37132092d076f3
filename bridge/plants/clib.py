"""The plant library (bridge/plants/c, built by `make install`) as a ctypes handle, plus the small
helpers every wrapper uses to hand numpy arrays to it without per-call conversion."""
import ctypes

import numpy as np

from . import _plantlib

lib = ctypes.CDLL(_plantlib.__file__)

c_double_p = ctypes.POINTER(ctypes.c_double)
c_uint64_p = ctypes.POINTER(ctypes.c_uint64)


def doubles(array: np.ndarray):
    """A double* into a contiguous float64 array (the caller keeps the array alive)."""
    assert array.dtype == np.float64 and array.flags.c_contiguous
    return array.ctypes.data_as(c_double_p)


def words(array: np.ndarray):
    """A uint64_t* into a contiguous uint64 array (an RNG's state)."""
    assert array.dtype == np.uint64 and array.flags.c_contiguous
    return array.ctypes.data_as(c_uint64_p)


def declare(name, restype, *argtypes):
    """lib.<name> with its signature set; returns the function."""
    fn = getattr(lib, name)
    fn.restype = restype
    fn.argtypes = list(argtypes)
    return fn


RNG_WORDS = 6
rng_seed = declare("coop_rng_seed", None, c_uint64_p, ctypes.c_uint64)
rng_normal = declare("coop_rng_normal", ctypes.c_double, c_uint64_p)


def new_rng(seed: int) -> np.ndarray:
    """A seeded stream's state (coop_rng_*: xoshiro256++ from splitmix64)."""
    state = np.zeros(RNG_WORDS, dtype=np.uint64)
    rng_seed(words(state), seed & 0xFFFFFFFFFFFFFFFF)
    return state
