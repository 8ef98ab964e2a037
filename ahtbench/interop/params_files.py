"""Read a params tree saved by a JAX stack into nested dicts of numpy arrays, without jax or flax.

Three formats, chosen by the file's first bytes rather than its name:

* flax's msgpack (``flax.serialization.to_bytes``): msgpack maps whose array leaves are msgpack
  extension type 1 holding ``(shape, dtype name, C-order bytes)``, scalars type 3 the same way;
  read with the `msgpack` library (the ``jaxmarl`` extra);
* ``.npz`` (``np.savez``): keys are the tree's paths joined by ``/`` (``params/Dense_0/kernel``);
* pickle of nested dicts of numpy arrays, read by an unpickler that builds nothing else, so a
  pickle cannot run code here.
"""

from __future__ import annotations

import io
import pickle
import zipfile
from pathlib import Path

import numpy as np

from ahtbench.errors import UserError

MSGPACK_NDARRAY, MSGPACK_COMPLEX, MSGPACK_SCALAR = 1, 2, 3
# flax splits arrays over 2**30 bytes into chunks; no policy network here is that large.
FLAX_CHUNKED = "__msgpack_chunked_array__"
PICKLE_PROTOCOL_BYTE = 0x80
NPZ_SEPARATORS = ("/", ".")

Tree = dict


class ParamsFileError(UserError):
    """A params file that cannot be read as a tree of arrays."""


def read_params_file(path: str | Path) -> Tree:
    """Nested dicts (str keys) of numpy arrays from a flax msgpack, ``.npz`` or pickle file.

    Raises:
        ParamsFileError: a missing file, an unknown format, or a file of that format that is
            malformed (the message names the file and what was wrong).
    """
    p = Path(path).expanduser()
    if not p.is_file():
        raise ParamsFileError(f"params file {path} does not exist")
    data = p.read_bytes()
    if data[:4] == b"PK\x03\x04":
        return _read_npz(p.name, data)
    if data[:1] == bytes([PICKLE_PROTOCOL_BYTE]):
        return _read_pickle(p.name, data)
    return _read_msgpack(p.name, data)


def _read_msgpack(name: str, data: bytes) -> Tree:
    try:
        import msgpack
    except ImportError:
        raise ParamsFileError(
            f"reading flax's msgpack ({name}) needs the msgpack library: "
            "pip install 'ahtbench[jaxmarl]'"
        ) from None

    def ext_hook(code: int, payload: bytes):
        if code == MSGPACK_NDARRAY:
            return _ndarray(payload)
        if code == MSGPACK_SCALAR:
            return _ndarray(payload)[()]
        if code == MSGPACK_COMPLEX:
            real, imag = msgpack.unpackb(payload)
            return complex(real, imag)
        raise ValueError(f"unknown msgpack extension type {code}")

    try:
        tree = msgpack.unpackb(data, ext_hook=ext_hook, raw=False, strict_map_key=False)
    except (ValueError, TypeError, msgpack.UnpackException) as err:
        raise ParamsFileError(
            f"params file {name} is not flax msgpack (flax.serialization.to_bytes), .npz or "
            f"pickle: {type(err).__name__}: {err}"
        ) from None
    if not isinstance(tree, dict):
        raise ParamsFileError(
            f"params file {name} holds a msgpack {type(tree).__name__}, not a params tree; "
            "save it with flax.serialization.to_bytes(params)"
        )
    if _contains_key(tree, FLAX_CHUNKED):
        raise ParamsFileError(f"params file {name} holds arrays over 1 GiB; not a policy MLP")
    return tree


def _ndarray(payload: bytes) -> np.ndarray:
    import msgpack

    shape, dtype, buffer = msgpack.unpackb(payload, raw=True)
    dtype = np.dtype(dtype.decode() if isinstance(dtype, bytes) else dtype)
    return np.frombuffer(buffer, dtype=dtype).reshape(shape).copy()


def _contains_key(tree, key: str) -> bool:
    if not isinstance(tree, dict):
        return False
    return key in tree or any(_contains_key(v, key) for v in tree.values())


def _read_npz(name: str, data: bytes) -> Tree:
    try:
        arrays = np.load(io.BytesIO(data), allow_pickle=False)
        flat = {key: arrays[key] for key in arrays.files}
    except (ValueError, OSError, zipfile.BadZipFile) as err:
        raise ParamsFileError(f"params file {name} is not a readable .npz: {err}") from None
    tree: Tree = {}
    for key, value in flat.items():
        sep = next((s for s in NPZ_SEPARATORS if s in key), "/")
        *parents, leaf = key.split(sep)
        node = tree
        for part in parents:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ParamsFileError(f"params file {name}: key {key} nests inside an array")
        node[leaf] = value
    return tree


class _ArraysOnlyUnpickler(pickle.Unpickler):
    """Builds dicts, lists and numpy arrays; refuses every other global (no code runs)."""

    ALLOWED = {
        ("numpy", "ndarray"),
        ("numpy", "dtype"),
        ("numpy.core.multiarray", "_reconstruct"),
        ("numpy._core.multiarray", "_reconstruct"),
        ("numpy.core.multiarray", "scalar"),
        ("numpy._core.multiarray", "scalar"),
        ("collections", "OrderedDict"),
    }

    def find_class(self, module: str, name: str):
        if (module, name) in self.ALLOWED:
            return super().find_class(module, name)
        raise pickle.UnpicklingError(
            f"it refers to {module}.{name}; only dicts of numpy arrays are read "
            "(convert with jax.device_get(params) before pickling)"
        )


def _read_pickle(name: str, data: bytes) -> Tree:
    try:
        tree = _ArraysOnlyUnpickler(io.BytesIO(data)).load()
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError, AttributeError) as err:
        raise ParamsFileError(
            f"params file {name} is a pickle ahtbench cannot read: {err}"
        ) from None
    if not isinstance(tree, dict):
        raise ParamsFileError(
            f"params file {name} holds a pickled {type(tree).__name__}, not a dict of arrays"
        )
    return tree
