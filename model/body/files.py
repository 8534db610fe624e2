"""Reading body-model files into plain NumPy arrays, without chumpy, scipy or smplx.

Formats:
- SMPL-layout ``.npz``: the keys of the official SMPL files (below). A matrix may instead be
  stored sparse as four arrays ``<key>__data``, ``<key>__indices``, ``<key>__indptr`` (CSR)
  and ``<key>__shape``; the embedded default body uses that for its weights and regressors.
- Official SMPL ``.pkl``: a pickled dict. The original v1.0/v1.1 files hold chumpy objects and
  a scipy sparse ``J_regressor``. A restricted unpickler maps chumpy and scipy classes to
  inert stubs and pulls the NumPy arrays out of their saved state; anything else it refuses.
- Extra joint regressors: ``.npy`` / ``.npz`` / ``.pkl`` holding one (K, M) matrix, dense or
  sparse, e.g. ``J_regressor_h36m.npy`` (17, 6890) or ``SMPL_to_J19.pkl`` (19, 6890).
"""

import _compat_pickle
import importlib
import pickle
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

SPARSE_PARTS = ("data", "indices", "indptr", "shape")


class BodyModelError(ValueError):
    """A body-model file is missing, unreadable, or holds an array of the wrong shape."""


class _Stub:
    """Inert stand-in for a chumpy or scipy object: it only keeps its pickled state."""

    stub_module = ""
    stub_name = ""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self.args = args

    def __setstate__(self, state: Any) -> None:
        self.state = state


_STUB_CLASSES: dict[tuple[str, str], type[_Stub]] = {}


def _stub_class(module: str, name: str) -> type[_Stub]:
    key = (module, name)
    if key not in _STUB_CLASSES:
        _STUB_CLASSES[key] = type(name, (_Stub,), {"stub_module": module, "stub_name": name})
    return _STUB_CLASSES[key]


def _numpy_module(module: str) -> Any:
    """Import a NumPy module by its pickled name (``numpy.core`` became ``numpy._core``)."""
    if module.startswith("numpy.core"):
        try:
            return importlib.import_module("numpy._core" + module[len("numpy.core") :])
        except ImportError:
            return importlib.import_module(module)
    return importlib.import_module(module)


_ALLOWED_NUMPY = {
    ("numpy", "ndarray"),
    ("numpy", "dtype"),
    ("numpy.core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"),
    ("numpy.core.numeric", "_frombuffer"),
    ("numpy._core.multiarray", "_reconstruct"),
    ("numpy._core.multiarray", "scalar"),
    ("numpy._core.numeric", "_frombuffer"),
}
# _codecs.encode rebuilds bytes in protocol-2 pickles written by Python 3.
_ALLOWED_BUILTINS = {
    ("copyreg", "_reconstructor"),
    ("builtins", "object"),
    ("builtins", "set"),
    ("_codecs", "encode"),
}


class _RestrictedUnpickler(pickle.Unpickler):
    """Loads NumPy arrays and plain containers; chumpy and scipy objects become `_Stub`s."""

    def __init__(self, file: Any, path: Path) -> None:
        super().__init__(file, encoding="latin1")
        self.path = path

    def find_class(self, module: str, name: str) -> Any:
        # Python 2 pickles name copy_reg / __builtin__; map them as pickle's fix_imports would.
        if (module, name) in _compat_pickle.NAME_MAPPING:
            module, name = _compat_pickle.NAME_MAPPING[(module, name)]
        module = _compat_pickle.IMPORT_MAPPING.get(module, module)
        if module.split(".")[0] in ("chumpy", "scipy"):
            return _stub_class(module, name)
        if (module, name) in _ALLOWED_NUMPY:
            return getattr(_numpy_module(module), name)
        if (module, name) in _ALLOWED_BUILTINS:
            return getattr(importlib.import_module(module), name)
        raise BodyModelError(
            f"{self.path}: refusing to unpickle {module}.{name}; only NumPy arrays, chumpy "
            "arrays and scipy sparse matrices are read from body-model pickles"
        )


def _sparse_to_dense(
    kind: str, data: Any, indices: Any, indptr: Any, shape: Any, where: str
) -> np.ndarray:
    """Densify a CSR or CSC matrix given by its arrays (duplicates add up, as in scipy)."""
    data, indices, indptr = np.asarray(data), np.asarray(indices), np.asarray(indptr)
    rows, cols = (int(s) for s in shape)
    major = rows if kind == "csr" else cols
    if indptr.shape != (major + 1,) or indices.shape != data.shape:
        raise BodyModelError(f"{where}: inconsistent sparse {kind} matrix of shape {(rows, cols)}")
    dense = np.zeros((rows, cols), dtype=np.float64)
    major_idx = np.repeat(np.arange(major), np.diff(indptr))
    if kind == "csr":
        np.add.at(dense, (major_idx, indices), data)
    else:
        np.add.at(dense, (indices, major_idx), data)
    return dense


def _unstub(value: Any, where: str) -> Any:
    """Turn a chumpy stub into its array and a scipy stub into a dense array."""
    if not isinstance(value, _Stub):
        return value
    state = getattr(value, "state", None)
    if not isinstance(state, dict):
        state = {}
    full_name = f"{value.stub_module}.{value.stub_name}"
    if value.stub_module.startswith("chumpy"):
        if "x" not in state:
            raise BodyModelError(
                f"{where}: a chumpy object of type {full_name} without a stored array 'x'; "
                "convert the file to plain NumPy arrays"
            )
        return np.asarray(_unstub(state["x"], where))
    fmt = value.stub_name[:3]
    if fmt in ("csr", "csc") and all(k in state for k in ("data", "indices", "indptr")):
        shape = state.get("_shape", state.get("shape"))
        if shape is None:
            raise BodyModelError(f"{where}: sparse matrix {full_name} without a shape")
        return _sparse_to_dense(
            fmt, state["data"], state["indices"], state["indptr"], shape, where
        )
    if fmt == "coo" and all(k in state for k in ("data", "row", "col")):
        shape = state.get("_shape", state.get("shape"))
        if shape is None:
            raise BodyModelError(f"{where}: sparse matrix {full_name} without a shape")
        dense = np.zeros(tuple(int(s) for s in shape), dtype=np.float64)
        np.add.at(dense, (np.asarray(state["row"]), np.asarray(state["col"])), state["data"])
        return dense
    raise BodyModelError(f"{where}: unsupported object of type {full_name}")


def read_pickle(path: Path) -> Any:
    """Unpickle a body-model file with the restricted unpickler; stubs become arrays."""
    try:
        with open(path, "rb") as f:
            obj = _RestrictedUnpickler(f, path).load()
    except BodyModelError:
        raise
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError, AttributeError) as e:
        raise BodyModelError(f"{path}: not a readable pickle ({type(e).__name__}: {e})") from e
    if isinstance(obj, dict):
        return {str(k): _unstub(v, f"{path}: key '{k}'") for k, v in obj.items()}
    return _unstub(obj, str(path))


def read_npz(path: Path) -> dict[str, np.ndarray]:
    """Read an ``.npz`` into a dict, densifying ``<key>__data/indices/indptr/shape`` groups."""
    try:
        with np.load(path, allow_pickle=False) as z:
            raw = {k: z[k] for k in z.files}
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as e:
        raise BodyModelError(f"{path}: not a readable .npz file ({type(e).__name__}: {e})") from e
    out: dict[str, np.ndarray] = {}
    sparse_keys = {k.rsplit("__", 1)[0] for k in raw if k.endswith("__indptr")}
    for key in sparse_keys:
        parts = {p: raw.get(f"{key}__{p}") for p in SPARSE_PARTS}
        missing = [p for p, v in parts.items() if v is None]
        if missing:
            raise BodyModelError(f"{path}: key '{key}': sparse matrix lacks {missing}")
        out[key] = _sparse_to_dense(
            "csr", parts["data"], parts["indices"], parts["indptr"], parts["shape"],
            f"{path}: key '{key}'",
        )  # fmt: skip
    for key, value in raw.items():
        if key.rsplit("__", 1)[0] not in sparse_keys:
            out[key] = value
    return out


def read_model_file(path: Path) -> dict[str, Any]:
    """Read an SMPL-layout ``.npz`` or ``.pkl`` body-model file into a dict of arrays."""
    if not path.is_file():
        raise BodyModelError(f"{path}: no such body-model file")
    suffix = path.suffix.lower()
    if suffix == ".npz":
        return dict(read_npz(path))
    if suffix == ".pkl":
        data = read_pickle(path)
        if not isinstance(data, dict):
            raise BodyModelError(f"{path}: expected a pickled dict of SMPL arrays")
        return data
    raise BodyModelError(f"{path}: unknown body-model format '{suffix}' (expected .npz or .pkl)")


def read_matrix_file(path: Path) -> np.ndarray:
    """Read a file holding one 2-D matrix (``.npy``, ``.npz`` with one array, or ``.pkl``)."""
    if not path.is_file():
        raise BodyModelError(f"{path}: no such regressor file")
    suffix = path.suffix.lower()
    value: Any
    if suffix == ".npy":
        try:
            value = np.load(path, allow_pickle=False)
        except (ValueError, OSError, EOFError) as e:
            raise BodyModelError(f"{path}: not a readable .npy file ({e})") from e
    elif suffix == ".npz":
        arrays = read_npz(path)
        if len(arrays) != 1:
            raise BodyModelError(f"{path}: expected one array, found keys {sorted(arrays)}")
        value = next(iter(arrays.values()))
    elif suffix == ".pkl":
        value = read_pickle(path)
        if isinstance(value, dict):
            matrices = [v for v in value.values() if isinstance(v, np.ndarray) and v.ndim == 2]
            if len(matrices) != 1:
                raise BodyModelError(f"{path}: expected one 2-D matrix, found keys {sorted(value)}")
            value = matrices[0]
    else:
        raise BodyModelError(f"{path}: unknown regressor format '{suffix}'")
    if not isinstance(value, np.ndarray) or value.ndim != 2:
        shape = getattr(value, "shape", type(value).__name__)
        raise BodyModelError(f"{path}: expected a (K, M) matrix, found {shape}")
    return value
