"""SHA-256 of dataset contents, computed while writing and recomputed by ``validate``.

A dataset's checksum is the SHA-256 of its values' C-order little-endian bytes, fed frame by
frame (rows along the first axis) so the writer can hash each frame as it appends it. For the
particle frame datasets only the rows that exist at each frame, ``[0, count[t])``, are hashed:
rows added later (emitted particles) pad earlier frames with NaN, which the hash must not see.

The metadata checksum (root attribute ``metadata_sha256``, schema 1.1) covers every attribute
of every object in the file except itself: parameters, seed, frame rate, body names, camera
sizes, units and the datasets' own ``sha256`` attributes. Each attribute enters as its path,
name and a canonical form of the value read back from the file (strings as text, numbers as
their little-endian bytes with dtype and shape), so the digest does not depend on how h5py
happens to return a value.
"""

from __future__ import annotations

import hashlib
import json

import h5py
import numpy as np

METADATA_ATTRIBUTE = "metadata_sha256"

def _little_endian_bytes(array: np.ndarray) -> memoryview:
    array = np.ascontiguousarray(array, dtype=array.dtype.newbyteorder("<"))
    return memoryview(array.reshape(-1).view(np.uint8))


class StreamHash:
    """Incremental SHA-256 of arrays appended in order."""

    def __init__(self):
        self._hash = hashlib.sha256()

    def update(self, array: np.ndarray) -> None:
        self._hash.update(_little_endian_bytes(array))

    def hexdigest(self) -> str:
        return self._hash.hexdigest()


def _canonical(value) -> list:
    if isinstance(value, bytes):
        value = value.decode("utf-8", errors="surrogateescape")
    if isinstance(value, str):
        return ["str", value]
    array = np.asarray(value)
    if array.dtype.kind in "OSU":
        texts = [v.decode("utf-8", errors="surrogateescape") if isinstance(v, bytes) else str(v) for v in array.ravel()]
        return ["str[]", list(array.shape), texts]
    array = np.ascontiguousarray(array, dtype=array.dtype.newbyteorder("<"))
    return [array.dtype.str, list(array.shape), array.tobytes().hex()]


def metadata_digest(handle: h5py.File) -> str:
    """SHA-256 (hex) of every attribute in an open episode file except ``metadata_sha256`` itself."""
    objects = [("/", handle)]
    handle.visititems(lambda name, obj: objects.append(("/" + name, obj)))
    entries = []
    for path, obj in objects:
        for name in obj.attrs:
            if path == "/" and name == METADATA_ATTRIBUTE:
                continue
            entries.append([path, name, _canonical(obj.attrs[name])])
    entries.sort(key=lambda entry: (entry[0], entry[1]))
    return hashlib.sha256(json.dumps(entries, separators=(",", ":")).encode()).hexdigest()


BLOCK_BYTES = 32 * 2**20  # datasets are read and hashed in blocks of about this size


def dataset_digest(dataset: h5py.Dataset, counts: np.ndarray | None = None) -> str:
    """SHA-256 (hex) of a dataset as the writer computed it, read in blocks.

    With `counts` (a particle frame dataset), frame t contributes only its rows ``[0, counts[t])``.
    """
    digest = StreamHash()
    if counts is not None:
        for frame, count in enumerate(np.asarray(counts)):
            digest.update(dataset[frame, : int(count)])
        return digest.hexdigest()
    if dataset.size:
        row_bytes = dataset.dtype.itemsize * max(1, int(np.prod(dataset.shape[1:], dtype=np.int64)))
        step = max(1, BLOCK_BYTES // row_bytes)
        for start in range(0, dataset.shape[0], step):
            digest.update(dataset[start : start + step])
    return digest.hexdigest()
