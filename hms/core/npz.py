"""Byte-reproducible compressed array archives (``.npz`` that ``numpy.load`` reads).

``numpy.savez_compressed`` stamps each member with the current time, so two runs never give the
same bytes; this writer uses a fixed timestamp and a fixed member order.
"""

from __future__ import annotations

import io
import os
import zipfile
from pathlib import Path

import numpy as np

from hms.core.io import atomic_path

_EPOCH = (1980, 1, 1, 0, 0, 0)


def save_npz(path: Path, arrays: dict[str, np.ndarray]) -> int:
    """Write ``arrays`` (in the given order) atomically; returns the file size in bytes.

    Streamed: each array goes through the compressor in numpy's 16 MiB chunks into a temporary
    file beside ``path``, never whole in memory again (built in memory, the 0.3 GB of pooled
    features of ``paper`` took three more copies of themselves). The same bytes as writing
    each member with ``ZipFile.writestr``. An OSError names ``path``."""
    path = Path(path)
    try:
        with atomic_path(path) as tmp, zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as z:
            for name, arr in arrays.items():
                arr = np.ascontiguousarray(arr)
                info = zipfile.ZipInfo(f"{name}.npy", date_time=_EPOCH)
                info.compress_type = zipfile.ZIP_DEFLATED
                info.external_attr = 0o644 << 16
                info._compresslevel = 3  # what writestr(compresslevel=3) sets: half the time of 6, 9% larger
                info.file_size = _npy_size(arr)  # as writestr knows it: the same zip64 decision
                with z.open(info, "w") as member:
                    np.lib.format.write_array(member, arr, allow_pickle=False)
    except OSError as e:
        if e.errno is not None and e.filename != str(path):
            raise OSError(e.errno, e.strerror or os.strerror(e.errno), str(path)) from None
        raise
    return path.stat().st_size


def _npy_size(arr: np.ndarray) -> int:
    """Bytes of ``arr`` as a ``.npy`` file: its header (format 1.0, or 2.0 when that is too
    small, as ``write_array`` chooses) and its data."""
    header = io.BytesIO()
    data = np.lib.format.header_data_from_array_1_0(arr)
    try:
        np.lib.format.write_array_header_1_0(header, data)
    except ValueError:
        header = io.BytesIO()
        np.lib.format.write_array_header_2_0(header, data)
    return len(header.getvalue()) + arr.nbytes


def load_npz(path: Path) -> dict[str, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as f:
            return {k: f[k] for k in f.files}
    except FileNotFoundError:
        raise FileNotFoundError(f"{path} does not exist: materialise the renders asset first") from None
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as e:
        raise ValueError(f"{path} is corrupt ({e}); delete it and rerun to regenerate") from None
