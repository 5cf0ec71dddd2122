"""Load dataset info pickles (mmdetection3d / VoteNet) without running arbitrary code.

A pickle can name any importable callable (``os.system`` included) and the standard unpickler
calls it. `load_pickle` admits only what numpy arrays, numpy scalars and builtin containers
need; any other global raises `UnsafePickleError` naming the file and the class.
"""

from __future__ import annotations

import io
import pickle
from pathlib import Path

# (module, name) pairs a numpy-and-containers pickle may reference. Numpy 2 writes
# ``numpy._core``; numpy 1 wrote ``numpy.core``. ``_codecs.encode`` rebuilds the raw bytes of
# arrays and scalars in protocol-2 pickles; ``_frombuffer`` is how protocol 5 stores arrays.
_ALLOWED = {
    ("numpy", "ndarray"),
    ("numpy", "dtype"),
    ("_codecs", "encode"),
    ("builtins", "set"),
    ("builtins", "frozenset"),
    ("builtins", "bytearray"),
    ("builtins", "complex"),
    ("collections", "OrderedDict"),
}
for _core in ("numpy.core", "numpy._core"):
    _ALLOWED |= {
        (f"{_core}.multiarray", "_reconstruct"),
        (f"{_core}.multiarray", "scalar"),
        (f"{_core}.numeric", "_frombuffer"),
    }


class UnsafePickleError(ValueError):
    """A pickle references a global outside the numpy/containers allow-list."""


class _RestrictedUnpickler(pickle.Unpickler):
    def __init__(self, file, source: str):
        super().__init__(file)
        self._source = source

    def find_class(self, module: str, name: str):
        if module == "__builtin__":  # protocol 0-2 pickles written by Python 2
            module = "builtins"
        if (module, name) in _ALLOWED:
            return super().find_class(module, name)
        # numpy dtype classes pickled by numpy 2 (e.g. numpy.dtypes.Float32DType) are harmless
        if module == "numpy.dtypes" and name.endswith("DType"):
            return super().find_class(module, name)
        raise UnsafePickleError(
            f"{self._source}: pickle references {module}.{name}, which is not allowed "
            "(only numpy arrays/dtypes/scalars and builtin containers are loaded)"
        )


def load_pickle(path) -> object:
    """Unpickle ``path`` admitting only numpy arrays, dtypes, scalars and builtin containers.

    Raises `UnsafePickleError` (a ValueError) for any other referenced class, and ValueError
    naming the file for a missing, truncated or corrupt pickle.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as err:
        raise ValueError(f"{path}: cannot read pickle ({err.strerror or err})") from None
    return loads_pickle(data, str(path))


def loads_pickle(data: bytes, source: str = "<bytes>") -> object:
    """`load_pickle` on bytes already in memory; ``source`` is named in errors."""
    try:
        return _RestrictedUnpickler(io.BytesIO(data), source).load()
    except UnsafePickleError:
        raise
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError, AttributeError, IndexError, KeyError) as err:
        raise ValueError(f"{source}: corrupt or truncated pickle ({type(err).__name__}: {err})") from None
