"""The optional compiler: numba when it is installed and wanted, a pure-NumPy path otherwise.

The compiled kernels of the model (the exact linear path, the stepping integrator, the element
law kernels) are written once for numba. Every one of them has a NumPy twin that is the
reference: tests pin the two together. ``MKM_KERNEL=numpy`` in the environment selects the NumPy
path for a whole process (``compiled()`` is False); ``use_compiled(False)`` does so in-process.
Compilation is cached on disk (numba ``cache=True``), so only the first run on a machine pays it;
``scripts/setup.sh`` warms the cache.
"""
from __future__ import annotations

import os

try:  # numba is a pinned dependency, but the model must work (slower) without it
    import numba as _numba
    import numba.core.config as _config
except ImportError:  # pragma: no cover - exercised on machines without numba
    _numba = None
else:
    # LLVM's superword vectoriser is off by default in numba; the kernels in lanes.py are
    # written for it (8 parameter sets per vector group), three times faster with it. Read at
    # the first compilation, so setting it here (before any kernel compiles) suffices.
    _config.SLP_VECTORIZE = 1

_wanted = os.environ.get('MKM_KERNEL', 'auto').strip().lower() != 'numpy'


def available() -> bool:
    """Return True when numba imported."""
    return _numba is not None


def compiled() -> bool:
    """Return True when the compiled kernels are used (numba there and not switched off)."""
    return _numba is not None and _wanted


def use_compiled(flag: bool) -> bool:
    """Switch the compiled kernels on or off in this process; returns the previous setting."""
    global _wanted
    before = _wanted
    _wanted = bool(flag)
    return before


def njit(*args, **kw):
    """Compile with numba (cache=True by default) when numba is there, else change nothing.

    Without numba a decorated function stays plain Python (never called on the hot path: the
    NumPy twins are used instead).
    """
    if _numba is None:
        if args and callable(args[0]):
            return args[0]
        return lambda f: f
    kw.setdefault('cache', True)
    return _numba.njit(*args, **kw)


def typeof(value):
    """Return numba's type of a Python value (numba must be installed)."""
    return _numba.typeof(value)


def first_class(kernel, signature):
    """Return a kernel compiled for ``signature`` as numba's first-class function object.

    Its address is looked up once; passing the dispatcher itself costs numba a look-up of its
    compile result in Python at every call. A kernel not compiled for ``signature`` is
    returned as it is (numba then types it at every call).
    """
    from numba.core.types.function_type import CompileResultWAP
    compiled = getattr(kernel, 'overloads', {}).get(signature.args)
    return kernel if compiled is None else CompileResultWAP(compiled)


def types():
    """Return numba's types module (None without numba)."""
    return None if _numba is None else _numba.types


# an unsigned index needs no negative-index wraparound code (lanes.mat_vec)
uint64 = int if _numba is None else _numba.uint64
