"""Byte-reproducible compressed array archives (``.npz`` that ``numpy.load`` reads).

``numpy.savez_compressed`` stamps each member with the current time, so two runs never give the
same bytes; this writer uses a fixed timestamp and a fixed member order.
"""

from __future__ import annotations

import io
import zipfile
from pathlib import Path

import numpy as np

from hms.core.io import atomic_write_bytes

_EPOCH = (1980, 1, 1, 0, 0, 0)


def save_npz(path: Path, arrays: dict[str, np.ndarray]) -> int:
    """Write ``arrays`` (in the given order) atomically; returns the file size in bytes."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as z:
        for name, arr in arrays.items():
            member = io.BytesIO()
            np.lib.format.write_array(member, np.ascontiguousarray(arr), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=_EPOCH)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            z.writestr(info, member.getvalue(), compresslevel=3)  # half the time of 6, 9% larger
    data = buf.getvalue()
    atomic_write_bytes(path, data)
    return len(data)


def load_npz(path: Path) -> dict[str, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as f:
            return {k: f[k] for k in f.files}
    except FileNotFoundError:
        raise FileNotFoundError(f"{path} does not exist: materialise the renders asset first") from None
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as e:
        raise ValueError(f"{path} is corrupt ({e}); delete it and rerun to regenerate") from None
