"""TFRecord framing: a file is a run of records, each

``uint64 length (little-endian) | uint32 masked CRC-32C of those 8 bytes | data |
uint32 masked CRC-32C of data``.

The checksum comes from ``google-crc32c`` (Google's C implementation, about 10 GB/s;
the ``tfrecord`` extra). The framing itself is written here, on purpose: the
``tfrecord`` package's reader checks neither CRC, reaches a record only through a
sidecar index file, and reports a damaged file as a bare RuntimeError; the
datasets need random access to any record by its offset (one read per item, in
any worker) and one-line errors naming the file and the record.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any

from pfnets.atomic import atomic_path
from pfnets.data.example import encode_example, missing_extra
from pfnets.errors import DatasetError

__all__ = [
    "crc32c",
    "masked_crc32c",
    "index_tfrecord",
    "read_record",
    "iter_tfrecord",
    "frame_record",
    "write_tfrecord",
]


try:
    import google_crc32c
except ImportError:
    raise missing_extra("google-crc32c") from None

_MASK_DELTA = 0xA282EAD8
_U32 = 0xFFFFFFFF
_HEADER = struct.Struct("<QI")  # length, masked CRC of the 8 length bytes
_FOOTER = struct.Struct("<I")  # masked CRC of the data


def crc32c(data: bytes | bytearray | memoryview) -> int:
    """CRC-32C (Castagnoli) of ``data``: ``crc32c(b"123456789") == 0xE3069283``."""
    return int(google_crc32c.value(data))


def masked_crc32c(data: bytes | bytearray | memoryview) -> int:
    """The TFRecord checksum of ``data``: CRC-32C rotated right by 15 bits plus 0xA282EAD8."""
    crc = crc32c(data)
    return ((((crc >> 15) | (crc << 17)) & _U32) + _MASK_DELTA) & _U32


def index_tfrecord(path: str | Path) -> list[tuple[int, int]]:
    """(offset of the data, length in bytes) of every record of the file at ``path``.

    Reads only the 12-byte headers (seeking over the data) and checks each length's
    CRC and that the file holds the whole record.

    Raises:
        DatasetError: naming the file and the record (truncated, bad length CRC).
    """
    path = Path(path)
    try:
        size = path.stat().st_size
        out: list[tuple[int, int]] = []
        with open(path, "rb") as f:
            offset = 0
            while offset < size:
                i = len(out)
                f.seek(offset)
                head = f.read(_HEADER.size)
                if len(head) < _HEADER.size:
                    raise DatasetError(
                        f"{path}: record {i}: truncated file ({size - offset} bytes of a "
                        f"{_HEADER.size}-byte record header)"
                    )
                length, crc = _HEADER.unpack(head)
                if masked_crc32c(head[:8]) != crc:
                    raise DatasetError(
                        f"{path}: record {i}: bad length CRC (corrupt file, or not a TFRecord file)"
                    )
                end = offset + _HEADER.size + length + _FOOTER.size
                if end > size:
                    raise DatasetError(
                        f"{path}: record {i}: truncated file (the record needs {length} bytes of "
                        f"data, the file ends {end - size} bytes short)"
                    )
                out.append((offset + _HEADER.size, length))
                offset = end
    except OSError as e:
        raise DatasetError(f"{path}: unreadable ({e.strerror or e})") from None
    return out


def read_record(
    path: str | Path, offset: int, length: int, index: int = 0, verify: bool = True
) -> bytes:
    """The data of one record (located by :func:`index_tfrecord`), its CRC checked.

    ``index`` is only for the error message. Raises DatasetError naming the file and
    the record when the file is short or the data's CRC does not match.
    """
    try:
        with open(path, "rb") as f:
            f.seek(offset)
            blob = f.read(length + _FOOTER.size)
    except OSError as e:
        raise DatasetError(f"{path}: record {index}: unreadable ({e.strerror or e})") from None
    if len(blob) < length + _FOOTER.size:
        raise DatasetError(f"{path}: record {index}: truncated file")
    data = blob[:length]
    if verify and masked_crc32c(data) != _FOOTER.unpack_from(blob, length)[0]:
        raise DatasetError(f"{path}: record {index}: bad data CRC (corrupt file)")
    return data


def iter_tfrecord(path: str | Path, verify: bool = True) -> Iterator[bytes]:
    """The data of every record of the file at ``path``, in order."""
    for i, (offset, length) in enumerate(index_tfrecord(path)):
        yield read_record(path, offset, length, i, verify)


def frame_record(data: bytes) -> bytes:
    """One record in TFRecord framing: header, ``data``, footer."""
    head = struct.pack("<Q", len(data))
    crcs = _FOOTER.pack(masked_crc32c(head)), _FOOTER.pack(masked_crc32c(data))
    return head + crcs[0] + bytes(data) + crcs[1]


def write_tfrecord(path: str | Path, records: Iterable[bytes | Mapping[str, Any]]) -> int:
    """Write ``records`` (serialized Examples, or feature mappings for
    :func:`~pfnets.data.example.encode_example`) to a TFRecord file at ``path``,
    atomically; returns how many were written."""
    n = 0
    with atomic_path(Path(path)) as tmp, open(tmp, "wb") as f:
        for rec in records:
            data = rec if isinstance(rec, bytes | bytearray) else encode_example(rec)
            f.write(frame_record(data))
            n += 1
    return n
