"""Scan files as (N, 3) / (N, 4) float32 arrays: KITTI `.bin` (x y z intensity float32), `.npy`,
and `.pcd` v0.7 with `DATA ascii` or `binary` (x y z [intensity] kept, other fields skipped)."""

from __future__ import annotations

from pathlib import Path
from typing import Union

import numpy as np

_PCD_TYPES = {("F", 4): "f4", ("F", 8): "f8", ("I", 1): "i1", ("I", 2): "i2", ("I", 4): "i4",
              ("I", 8): "i8", ("U", 1): "u1", ("U", 2): "u2", ("U", 4): "u4", ("U", 8): "u8"}


def read_scan(path: Union[str, Path]) -> np.ndarray:
    """The points of a scan file; ValueError names what is wrong."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".bin":
        raw = np.fromfile(path, dtype="<f4")
        if raw.size % 4:
            raise ValueError(f"{path}: {raw.size * 4} bytes is not a whole number of KITTI "
                             "points (16 bytes: x y z intensity float32)")
        return raw.reshape(-1, 4)
    if suffix == ".npy":
        return np.load(path)
    if suffix == ".pcd":
        return _read_pcd(path)
    raise ValueError(f"{path}: unknown scan format {suffix!r} (.bin, .npy and .pcd are read; "
                     "or pass an (N, 3) / (N, 4) array)")


def _read_pcd(path: Path) -> np.ndarray:
    raw = path.read_bytes()
    header, offset = {}, 0
    while True:
        end = raw.find(b"\n", offset)
        if end < 0:
            raise ValueError(f"{path}: the PCD header ends without a DATA line")
        line = raw[offset:end].decode("ascii", "replace").strip()
        offset = end + 1
        if not line or line.startswith("#"):
            continue
        key, *values = line.split()
        header[key.upper()] = values
        if key.upper() == "DATA":
            break
    names, sizes, types = header.get("FIELDS", []), header.get("SIZE", []), header.get("TYPE", [])
    counts = header.get("COUNT", ["1"] * len(names))
    points = int(header.get("POINTS", ["0"])[0])
    if not {"x", "y", "z"} <= set(names):
        raise ValueError(f"{path}: the PCD fields {names} lack x, y or z")
    fields = []
    for name, size, ty, count in zip(names, sizes, types, counts):
        code = _PCD_TYPES.get((ty, int(size)))
        if code is None:
            raise ValueError(f"{path}: field {name} has TYPE {ty} SIZE {size}")
        fields.append((name if name != "_" else f"_pad{len(fields)}", "<" + code, int(count)))
    dtype = np.dtype([(n, t) if c == 1 else (n, t, (c,)) for n, t, c in fields])
    data = header["DATA"][0].lower()
    if data == "binary":
        records = np.frombuffer(raw, dtype=dtype, count=points, offset=offset)
    elif data == "ascii":
        columns = [n for n, _, c in fields for _ in range(c)]
        table = np.loadtxt(raw[offset:].decode().splitlines(), ndmin=2)
        records = {n: table[:, columns.index(n)] for n in ("x", "y", "z", "intensity")
                   if n in columns}
    else:
        raise ValueError(f"{path}: DATA {data} is not read by the Python client (ascii, binary); "
                         "the server and `scancov` read binary_compressed too")
    keep = ["x", "y", "z"] + (["intensity"] if "intensity" in names else [])
    return np.stack([np.asarray(records[n], dtype=np.float32) for n in keep], axis=1)
