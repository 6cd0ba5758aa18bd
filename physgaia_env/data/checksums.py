"""SHA-256 of dataset contents, computed while writing and recomputed by ``validate``.

A dataset's checksum is the SHA-256 of its values' C-order little-endian bytes, fed frame by
frame (rows along the first axis) so the writer can hash each frame as it appends it. For the
particle frame datasets only the rows that exist at each frame, ``[0, count[t])``, are hashed:
rows added later (emitted particles) pad earlier frames with NaN, which the hash must not see.
"""

from __future__ import annotations

import hashlib

import numpy as np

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
