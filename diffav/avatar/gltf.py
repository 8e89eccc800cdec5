"""A small binary-glTF (GLB) builder on numpy and json: one buffer, its views and accessors, and
the JSON around them, written as the glTF 2.0 spec (and the Khronos validator) wants them.

trimesh writes glTF, but not skins or animations; this builder holds only what the avatar export
needs, so every field is one the export sets on purpose. Conventions of the spec it keeps:

- every buffer view starts at a multiple of 4 bytes (the largest component is 4 bytes), and the
  binary chunk is padded with zeros, the JSON chunk with spaces, to a multiple of 4;
- accessors of vertex attributes and of animation inputs carry ``min``/``max``, taken from the
  stored values themselves (float32), so they match what a reader computes exactly;
- vertex attributes and indices get their ``target``; other views (inverse bind matrices,
  animation keys, the image) none, as the spec asks.
"""

from __future__ import annotations

import json
import struct

import numpy as np

# glTF componentType codes and accessor types by trailing shape.
COMPONENT = {np.dtype(np.int8): 5120, np.dtype(np.uint8): 5121, np.dtype(np.int16): 5122,
             np.dtype(np.uint16): 5123, np.dtype(np.uint32): 5125, np.dtype(np.float32): 5126}
TYPE = {(): "SCALAR", (2,): "VEC2", (3,): "VEC3", (4,): "VEC4", (4, 4): "MAT4"}
ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963
# Sampler filters and wraps.
LINEAR, LINEAR_MIPMAP_LINEAR, CLAMP_TO_EDGE = 9729, 9987, 33071

_GLB_MAGIC, _JSON, _BIN = 0x46546C67, 0x4E4F534A, 0x004E4942


class GLBBuilder:
    """Collects binary data and glTF JSON objects; :meth:`glb` returns the file's bytes.

    The JSON lists (``nodes``, ``meshes``, ...) are plain attributes: callers append dicts to
    them and use the returned index, as glTF refers to objects by index.
    """

    def __init__(self, generator: str = "diffav"):
        self._chunks: list[bytes] = []
        self._length = 0
        self.gltf: dict = {"asset": {"version": "2.0", "generator": generator}, "buffers": [], "bufferViews": [], "accessors": []}

    def _list(self, key: str) -> list:
        return self.gltf.setdefault(key, [])

    def add(self, key: str, obj: dict) -> int:
        """Append ``obj`` to the top-level list ``key`` (``nodes``, ``materials``, ...); its index."""
        items = self._list(key)
        items.append(obj)
        return len(items) - 1

    def view(self, data: bytes, target: int | None = None) -> int:
        """A buffer view of ``data`` (placed at the next 4-byte boundary); its index."""
        pad = -self._length % 4
        if pad:
            self._chunks.append(b"\0" * pad)
            self._length += pad
        view = {"buffer": 0, "byteOffset": self._length, "byteLength": len(data)}
        if target is not None:
            view["target"] = target
        self._chunks.append(bytes(data))
        self._length += len(data)
        return self.add("bufferViews", view)

    def accessor(self, array: np.ndarray, target: int | None = None, bounds: bool = False,
                 normalized: bool = False, view: int | None = None, offset: int = 0) -> int:
        """An accessor of ``array`` (N, *element shape) in its own new view, or at byte ``offset``
        of an existing ``view`` (which must hold it in this dtype, tightly packed).

        Args:
            array: (N,), (N, 2|3|4) or (N, 4, 4) of a glTF component dtype. MAT4s are stored
                column-major, as glTF wants: pass them as ordinary (row-major) matrices.
            bounds: write ``min`` / ``max`` (per component, over the stored values).
            normalized: integer components read as [0, 1] (weights stored as unsigned ints).
        """
        a = np.asarray(array)
        if a.dtype not in COMPONENT:
            raise TypeError(f"glTF has no component type for {a.dtype}")
        kind = TYPE[a.shape[1:]]
        stored = np.ascontiguousarray(a.transpose(0, 2, 1) if kind == "MAT4" else a)
        if view is None:
            view = self.view(stored.tobytes(), target)
        acc = {"bufferView": view, "componentType": COMPONENT[a.dtype], "count": int(a.shape[0]), "type": kind}
        if offset:
            acc["byteOffset"] = int(offset)
        if normalized:
            acc["normalized"] = True
        if bounds:
            flat = stored.reshape(len(stored), -1)
            cast = float if a.dtype.kind == "f" else int
            acc["min"] = [cast(x) for x in flat.min(0)]
            acc["max"] = [cast(x) for x in flat.max(0)]
        return self.add("accessors", acc)

    def glb(self) -> bytes:
        """The GLB file: header, JSON chunk, binary chunk."""
        binary = b"".join(self._chunks)
        binary += b"\0" * (-len(binary) % 4)
        gltf = dict(self.gltf)
        if binary:
            gltf["buffers"] = [{"byteLength": len(binary)}]
        else:
            for key in ("buffers", "bufferViews", "accessors"):
                if not gltf[key]:
                    del gltf[key]
        text = json.dumps(gltf, separators=(",", ":"), allow_nan=False).encode()
        text += b" " * (-len(text) % 4)
        chunks = struct.pack("<II", len(text), _JSON) + text
        if binary:
            chunks += struct.pack("<II", len(binary), _BIN) + binary
        return struct.pack("<III", _GLB_MAGIC, 2, 12 + len(chunks)) + chunks


def read_glb(data: bytes) -> tuple[dict, bytes]:
    """(glTF JSON, binary chunk) of a GLB's bytes.

    Raises:
        ValueError: not a version-2 GLB, or chunks that do not fit the header.
    """
    if len(data) < 20:
        raise ValueError("too short for a GLB")
    magic, version, length = struct.unpack_from("<III", data, 0)
    if magic != _GLB_MAGIC or version != 2 or length != len(data):
        raise ValueError("not a glTF 2.0 binary (GLB) file")
    n, kind = struct.unpack_from("<II", data, 12)
    if kind != _JSON or 20 + n > len(data):
        raise ValueError("GLB without a JSON chunk first")
    gltf = json.loads(data[20:20 + n])
    binary = b""
    if 20 + n + 8 <= len(data):
        m, kind = struct.unpack_from("<II", data, 20 + n)
        if kind == _BIN:
            binary = data[28 + n:28 + n + m]
    return gltf, binary


def accessor_array(gltf: dict, binary: bytes, index: int) -> np.ndarray:
    """The data of accessor ``index`` as numpy (count, *element shape); MAT4s back in row-major
    form; normalized integers as float32 in [0, 1]. Tightly packed views only (what
    :class:`GLBBuilder` writes)."""
    acc = gltf["accessors"][index]
    view = gltf["bufferViews"][acc["bufferView"]]
    dtype = next(d for d, c in COMPONENT.items() if c == acc["componentType"])
    shape = next(s for s, t in TYPE.items() if t == acc["type"])
    if view.get("byteStride"):
        raise ValueError("strided buffer views are not read here")
    start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    count = acc["count"] * int(np.prod(shape, dtype=np.int64))
    a = np.frombuffer(binary, dtype, count, start).reshape((acc["count"], *shape))
    if acc["type"] == "MAT4":
        a = a.transpose(0, 2, 1)
    if acc.get("normalized"):
        a = a.astype(np.float32) / np.float32(np.iinfo(dtype).max)
    return np.array(a)
