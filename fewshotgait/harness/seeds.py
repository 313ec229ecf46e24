"""The package's one seed scheme, and the data's fingerprint.

Every random draw of a run comes from a seed derived from the suite seed and the names of what it is
for (`derive_seed`), so adding a method or a fold changes no other draw (fewshotgait.harness.cells says
which draws exist). A dataset is fingerprinted by its content, so identities name the data that ran.
"""
from __future__ import annotations

import hashlib

import numpy as np

from fewshotgait.data.schema import Dataset


def derive_seed(*parts) -> int:
    digest = hashlib.sha256("\x1f".join(map(str, parts)).encode()).digest()
    return int.from_bytes(digest[:8], "little") >> 1


def data_fingerprint(dataset: Dataset) -> str:
    h = hashlib.sha256(f"{dataset.name}|{dataset.fs_hz}|{dataset.channels}".encode())
    for t in dataset.trials:
        h.update(f"{t.subject}|{t.trial}|{t.frames}".encode())
        for array in (t.signals, t.mode, t.phase, t.incline_deg):
            h.update(np.ascontiguousarray(array).tobytes())
    return h.hexdigest()[:16]
