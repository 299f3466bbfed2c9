"""A trajectory as a stream of bytes: NetCDF in the 64-bit data format (CDF-5), written in one pass.

A NetCDF-4 (HDF5) file cannot be written to a pipe, and copying a running run's file
means a second file on disk per download. The classic NetCDF formats can: the header
says where every variable starts, and the frames follow one after another. So a
download is the header of the frames written when it began (their count, the global
attributes, every variable with its attributes) and then those frames, read from the
trajectory a few at a time under its shared lock. Frames once written never change
(the writer only appends), so the stream is a consistent copy of the file as it was
when the download began, whatever the writer does meanwhile; xarray and netCDF4 open
it like the original.

Format: https://docs.unidata.ucar.edu/netcdf-c/current/file_format_specifications.html
(big-endian; in CDF-5 counts, dimension ids, sizes and offsets are 64-bit).
"""

from __future__ import annotations

import os
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field

import netCDF4
import numpy as np

from sphflow.trajectory import file_lock

_DIMENSION, _VARIABLE, _ATTRIBUTE = 0x0A, 0x0B, 0x0C
_CHAR = 2
_TYPES = {np.dtype("i1"): 1, np.dtype("i2"): 3, np.dtype("i4"): 4, np.dtype("f4"): 5, np.dtype("f8"): 6,
          np.dtype("u1"): 7, np.dtype("u2"): 8, np.dtype("u4"): 9, np.dtype("i8"): 10, np.dtype("u8"): 11}
# read this many bytes of frames per visit to the file, so the lock is held briefly
BATCH_BYTES = 8 << 20


def _pad(n: int) -> int:
    return (4 - n % 4) % 4


def _name(text: str) -> bytes:
    raw = text.encode()
    return struct.pack(">q", len(raw)) + raw + b"\0" * _pad(len(raw))


def _attributes(attrs: dict) -> bytes:
    if not attrs:
        return struct.pack(">iq", 0, 0)
    out = [struct.pack(">iq", _ATTRIBUTE, len(attrs))]
    for key, value in attrs.items():
        if isinstance(value, str):
            raw, kind, count = value.encode(), _CHAR, len(value.encode())
        else:
            arr = np.atleast_1d(np.asarray(value))
            if arr.dtype.kind == "b":
                arr = arr.astype("i1")
            if arr.dtype not in _TYPES:
                arr = arr.astype("f8" if arr.dtype.kind == "f" else "i8")
            raw, kind, count = arr.astype(arr.dtype.newbyteorder(">")).tobytes(), _TYPES[arr.dtype], arr.size
        out.append(_name(key) + struct.pack(">iq", kind, count) + raw + b"\0" * _pad(len(raw)))
    return b"".join(out)


@dataclass
class _Var:
    name: str
    dims: tuple[str, ...]
    dtype: np.dtype
    attrs: dict
    record: bool
    shape: tuple[int, ...]  # of one record for record variables
    data: np.ndarray | None = None  # the values, for variables read whole at the start
    begin: int = 0
    vsize: int = field(default=0)


@dataclass
class Layout:
    """What a download holds, fixed when it begins: the frames, the header, the total size."""

    frames: int
    header: bytes
    variables: list[_Var]
    size: int


def layout(path: str | os.PathLike, timeout: float | None = None) -> Layout:
    """Read the structure, the attributes and the small variables of a trajectory (one visit, under its lock).

    Raises what opening the file raises (OSError for a file that is not NetCDF or is
    truncated), or :class:`~sphflow.trajectory.LockTimeout`."""
    with file_lock(path, exclusive=False, timeout=timeout):
        with netCDF4.Dataset(path, "r") as nc:
            record_dim = next((d.name for d in nc.dimensions.values() if d.isunlimited()), None)
            frames = len(nc.dimensions[record_dim]) if record_dim else 0
            dims = {d.name: (0 if d.isunlimited() else len(d)) for d in nc.dimensions.values()}
            gattrs = {k: nc.getncattr(k) for k in nc.ncattrs()}
            variables = []
            for v in nc.variables.values():
                v.set_auto_maskandscale(False)
                dtype = np.dtype(v.dtype)
                if dtype not in _TYPES:
                    raise OSError(f"variable {v.name} has type {dtype}, which the download format cannot hold")
                record = bool(v.dimensions) and v.dimensions[0] == record_dim
                shape = tuple(dims[d] for d in v.dimensions[1:]) if record else tuple(v.shape)
                var = _Var(v.name, v.dimensions, dtype, {k: v.getncattr(k) for k in v.ncattrs()}, record, shape)
                if not record or len(v.dimensions) == 1:
                    # fixed variables and per-frame scalars: small, read now
                    var.data = np.asarray(v[:frames] if record else v[:], dtype=dtype)
                variables.append(var)
    return _header(frames, dims, gattrs, variables)


def _header(frames: int, dims: dict, gattrs: dict, variables: list[_Var]) -> Layout:
    dim_ids = {name: k for k, name in enumerate(dims)}
    dim_part = struct.pack(">iq", _DIMENSION, len(dims)) + b"".join(
        _name(n) + struct.pack(">q", size) for n, size in dims.items()) if dims else struct.pack(">iq", 0, 0)
    records = [v for v in variables if v.record]
    for v in variables:
        raw = v.dtype.itemsize * int(np.prod(v.shape, dtype=np.int64))
        # the one exception of the format: a lone record variable is not padded
        v.vsize = raw if (v.record and len(records) == 1) else raw + _pad(raw)

    def var_part(begins: list[int]) -> bytes:
        if not variables:
            return struct.pack(">iq", 0, 0)
        out = [struct.pack(">iq", _VARIABLE, len(variables))]
        for v, begin in zip(variables, begins):
            out.append(_name(v.name) + struct.pack(">q", len(v.dims))
                       + b"".join(struct.pack(">q", dim_ids[d]) for d in v.dims)
                       + _attributes(v.attrs) + struct.pack(">iqq", _TYPES[v.dtype], v.vsize, begin))
        return b"".join(out)

    fixed = b"CDF\x05" + struct.pack(">q", frames) + dim_part + _attributes(gattrs)
    header_size = len(fixed) + len(var_part([0] * len(variables)))  # offsets have a fixed width
    offset = header_size
    for v in variables:
        if not v.record:
            v.begin, offset = offset, offset + v.vsize
    record_size = sum(v.vsize for v in records)
    for v in records:
        v.begin, offset = offset, offset + v.vsize
    offset = records[0].begin + frames * record_size if records else offset
    header = fixed + var_part([v.begin for v in variables])
    return Layout(frames, header, variables, offset)


def _bytes(values: np.ndarray, vsize: int) -> bytes:
    raw = np.ascontiguousarray(values).astype(values.dtype.newbyteorder(">")).tobytes()
    return raw + b"\0" * (vsize - len(raw))


def stream(path: str | os.PathLike, lay: Layout, timeout: float | None = None) -> Iterator[bytes]:
    """The bytes of the download laid out by :func:`layout`: header, fixed variables, then the frames."""
    yield lay.header
    for v in lay.variables:
        if not v.record:
            yield _bytes(v.data, v.vsize)
    records = [v for v in lay.variables if v.record]
    frame_bytes = max(sum(v.vsize for v in records), 1)
    batch = max(1, BATCH_BYTES // frame_bytes)
    for k0 in range(0, lay.frames, batch):
        k1 = min(k0 + batch, lay.frames)
        big = {}
        with file_lock(path, exclusive=False, timeout=timeout):
            with netCDF4.Dataset(path, "r") as nc:
                for v in records:
                    if v.data is None:
                        nc[v.name].set_auto_maskandscale(False)
                        big[v.name] = np.asarray(nc[v.name][k0:k1], dtype=v.dtype)
        parts = []
        for k in range(k0, k1):
            for v in records:
                parts.append(_bytes(v.data[k] if v.data is not None else big[v.name][k - k0], v.vsize))
        yield b"".join(parts)
