"""Save / restore an arbitrary pytree (whole training state) as ONE safetensors file. No pickle.

File layout: one tensor per leaf, named by its key path (`jax.tree_util.keystr`), in the leaf's own
dtype (bfloat16 etc. included). The safetensors header metadata (str -> str) holds:
  "gtsjax_checkpoint": format version,
  "leaves":  JSON list of {"name", "dtype", "shape", "kind", "crc32"} in tree order; kind is
             "array", "prng_key" (typed key, stored as `jax.random.key_data`, with "impl"),
             "int" / "float" / "bool" (Python scalars),
  "treedef": str(treedef), informative only; the template passed to `restore` gives the structure,
  "user":    JSON of the caller's `metadata` (config, curriculum stage, ...).

Writes are atomic: a temporary file in the same directory, fsync, os.replace, fsync of the directory.
A crash mid-save leaves the previous checkpoint intact. Every problem on restore raises
`CheckpointError` naming the file and the problem.
"""

from __future__ import annotations

import json
import os
import zlib
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import safetensors
import safetensors.numpy

from gtsjax.atomic import atomic_path

FORMAT_VERSION = "1"


class CheckpointError(RuntimeError):
    """A checkpoint that cannot be written or restored; the message names the file and the problem."""


def _save_file(tensors: dict, path: str, metadata: dict) -> None:  # indirection for fault-injection tests
    safetensors.numpy.save_file(tensors, path, metadata=metadata)


def _crc(arr: np.ndarray) -> int:
    return zlib.crc32(np.require(arr, requirements="C").reshape(-1).view(np.uint8))


def _is_prng_key(x) -> bool:
    return isinstance(x, jax.Array) and jnp.issubdtype(x.dtype, jax.dtypes.prng_key)


def _flatten(tree) -> tuple[list, Any]:
    leaves, treedef = jax.tree_util.tree_flatten_with_path(tree)
    return leaves, treedef


def _leaf_record(name: str, x) -> tuple[dict, np.ndarray]:
    if _is_prng_key(x):
        arr = np.asarray(jax.random.key_data(x))
        rec = {"kind": "prng_key", "impl": str(jax.random.key_impl(x))}
    elif isinstance(x, (bool, np.bool_)) and not isinstance(x, np.ndarray):
        arr, rec = np.asarray(x, np.bool_), {"kind": "bool"}
    elif isinstance(x, int) and not isinstance(x, bool):
        arr, rec = np.asarray(x, np.int64), {"kind": "int"}
    elif isinstance(x, float):
        arr, rec = np.asarray(x, np.float64), {"kind": "float"}
    elif isinstance(x, (jax.Array, np.ndarray, np.generic)):
        arr, rec = np.asarray(x), {"kind": "array"}
    else:
        raise CheckpointError(f"checkpoint: leaf {name} has unsupported type {type(x).__name__}")
    arr = np.require(arr, requirements="C")  # (ascontiguousarray would turn () into (1,))
    rec.update(name=name, dtype=str(arr.dtype), shape=list(arr.shape), crc32=_crc(arr))
    return rec, arr


def save(path: str | os.PathLike, tree, metadata: dict | None = None) -> None:
    """Write `tree` (any pytree of arrays / typed keys / Python scalars) to `path` atomically.

    `metadata` is any JSON-serialisable dict (e.g. `dataclasses.asdict(config)`); read it back
    with `read_metadata`.
    """
    path = os.fspath(path)
    leaves, treedef = _flatten(tree)
    records, tensors = [], {}
    for kp, x in leaves:
        name = jax.tree_util.keystr(kp) or "<root>"
        if name in tensors:
            raise CheckpointError(f"{path}: two leaves share the name {name}")
        rec, arr = _leaf_record(name, x)
        records.append(rec)
        tensors[name] = arr
    try:
        user = json.dumps(metadata if metadata is not None else {}, sort_keys=True)
    except TypeError as e:
        raise CheckpointError(f"{path}: metadata is not JSON-serialisable: {e}") from None
    meta = {"gtsjax_checkpoint": FORMAT_VERSION, "leaves": json.dumps(records), "treedef": str(treedef), "user": user}

    with atomic_path(path, durable=True) as tmp:
        _save_file(tensors, tmp, meta)


def _read_header(path: str) -> tuple[dict, list]:
    """(safetensors metadata, leaf records) from the file's header, without reading any tensor."""
    if not os.path.exists(path):
        raise CheckpointError(f"{path}: checkpoint file not found")
    try:
        with safetensors.safe_open(path, framework="numpy") as f:
            meta = f.metadata() or {}
        if meta.get("gtsjax_checkpoint") != FORMAT_VERSION:
            raise CheckpointError(
                f"{path}: not a gtsjax checkpoint of format {FORMAT_VERSION} (found {meta.get('gtsjax_checkpoint')!r})")
        records = json.loads(meta["leaves"])
        if not (isinstance(records, list) and all(
                isinstance(r, dict) and isinstance(r.get("name"), str) and {"kind", "dtype", "shape", "crc32"} <= r.keys()
                for r in records)):
            raise CheckpointError(f"{path}: corrupt checkpoint header (field 'leaves' is not a list of leaf "
                                  "records with name, kind, dtype, shape and crc32)")
        return meta, records
    except CheckpointError:
        raise
    except Exception as e:  # safetensors raises SafetensorError / OSError / ValueError for bad files
        raise CheckpointError(f"{path}: corrupt or unreadable checkpoint ({type(e).__name__}: {e})") from None


def _read(path: str) -> tuple[dict, dict]:
    meta, records = _read_header(path)
    try:
        tensors = safetensors.numpy.load_file(path)
    except Exception as e:
        raise CheckpointError(f"{path}: corrupt or unreadable checkpoint ({type(e).__name__}: {e})") from None
    return meta, {"records": records, "tensors": tensors}


def read_metadata(path: str | os.PathLike) -> dict:
    """The user metadata dict stored by `save`, from the header alone (a 1e6-transition buffer is
    not read; `restore` checks the tensors)."""
    path = os.fspath(path)
    meta, _ = _read_header(path)
    try:
        user = json.loads(meta.get("user", "{}"))
    except json.JSONDecodeError as e:
        raise CheckpointError(f"{path}: corrupt metadata ({e})") from None
    if not isinstance(user, dict):
        raise CheckpointError(f"{path}: metadata is a JSON {type(user).__name__}; expected an object")
    return user


def leaf_names(path: str | os.PathLike) -> list[str]:
    """The saved leaves' key paths (`jax.tree_util.keystr`), in order, from the header alone."""
    path = os.fspath(path)
    _, records = _read_header(path)
    return [r["name"] for r in records]  # (_read_header checked the records)


def restore(path: str | os.PathLike, template):
    """Read `path` into the structure of `template`, checking names, dtypes, shapes and checksums.

    Returns a pytree like `template` whose leaves are bit-identical to what was saved: jax arrays for
    array leaves, typed keys for key leaves, Python scalars for Python-scalar leaves.
    """
    path = os.fspath(path)
    _, body = _read(path)
    records, tensors = body["records"], body["tensors"]
    leaves, treedef = _flatten(template)
    if len(records) != len(leaves):
        # Name the first leaf that differs: a bare count does not say which part of the state changed.
        names = [jax.tree_util.keystr(kp) or "<root>" for kp, _ in leaves]
        i = next((j for j, (r, n) in enumerate(zip(records, names)) if r["name"] != n), min(len(records), len(names)))
        saved = records[i]["name"] if i < len(records) else "(none)"
        want = names[i] if i < len(names) else "(none)"
        raise CheckpointError(f"{path}: checkpoint has {len(records)} leaves, template has {len(leaves)}; first "
                              f"difference: leaf {saved} where the template has {want} (saved with another "
                              "state layout, e.g. by an older gtsjax)")
    out = []
    for (kp, t), rec in zip(leaves, records):
        name = jax.tree_util.keystr(kp) or "<root>"
        want_rec, _ = _describe(name, t)
        if rec["name"] != name:
            raise CheckpointError(f"{path}: leaf {rec['name']} where the template has {name}")
        if rec["kind"] != want_rec["kind"] or rec["dtype"] != want_rec["dtype"] or list(rec["shape"]) != want_rec["shape"]:
            raise CheckpointError(
                f"{path}: leaf {name} is {rec['kind']} {rec['dtype']}{tuple(rec['shape'])}, template expects "
                f"{want_rec['kind']} {want_rec['dtype']}{tuple(want_rec['shape'])}")
        arr = tensors.get(name)
        if arr is None:
            raise CheckpointError(f"{path}: tensor {name} missing")
        if str(arr.dtype) != rec["dtype"] or list(arr.shape) != list(rec["shape"]):
            raise CheckpointError(f"{path}: tensor {name} stored as {arr.dtype}{arr.shape}, header says "
                                  f"{rec['dtype']}{tuple(rec['shape'])}")
        if _crc(arr) != rec["crc32"]:
            raise CheckpointError(f"{path}: checksum mismatch in tensor {name} (file corrupt)")
        kind = rec["kind"]
        if kind == "prng_key":
            if rec.get("impl") != want_rec.get("impl"):
                raise CheckpointError(f"{path}: key {name} has impl {rec.get('impl')}, template {want_rec.get('impl')}")
            out.append(jax.random.wrap_key_data(jnp.asarray(arr), impl=jax.random.key_impl(t)))
        elif kind == "int":
            out.append(int(arr))
        elif kind == "float":
            out.append(float(arr))
        elif kind == "bool":
            out.append(bool(arr))
        elif isinstance(t, np.generic):
            out.append(np.array(arr)[()])  # numpy scalar stays numpy (no int64 -> int32 in jnp)
        elif isinstance(t, np.ndarray):
            out.append(np.array(arr))
        else:
            out.append(jnp.asarray(arr))
    return jax.tree_util.tree_unflatten(treedef, out)


def _describe(name: str, x) -> tuple[dict, None]:
    """What `_leaf_record` would record for `x`, without copying device arrays to the host."""
    if _is_prng_key(x):
        kd = jax.eval_shape(jax.random.key_data, x)
        return {"kind": "prng_key", "impl": str(jax.random.key_impl(x)), "dtype": str(kd.dtype),
                "shape": list(kd.shape)}, None
    if isinstance(x, (bool, np.bool_)) and not isinstance(x, np.ndarray):
        return {"kind": "bool", "dtype": "bool", "shape": []}, None
    if isinstance(x, int):
        return {"kind": "int", "dtype": "int64", "shape": []}, None
    if isinstance(x, float):
        return {"kind": "float", "dtype": "float64", "shape": []}, None
    if hasattr(x, "dtype") and hasattr(x, "shape"):
        return {"kind": "array", "dtype": str(np.dtype(x.dtype)), "shape": list(x.shape)}, None
    raise CheckpointError(f"checkpoint: template leaf {name} has unsupported type {type(x).__name__}")
