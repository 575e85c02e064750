"""CRC-32 checksums of mcap files: written after rosbags closes a bag, verified before reading.

rosbags 0.11.9 writes every mcap checksum as 0 ("not available"): the ``uncompressed_crc`` of
each Chunk record, the ``data_section_crc`` of DataEnd and the ``summary_crc`` of the Footer.
So a flipped bit in a message payload changes a metric without any error. This module fills
the three in place (every field has a fixed size, so nothing moves) and checks them again on
reading. The definitions are those of the mcap specification (https://mcap.dev/spec), CRC-32
as :func:`zlib.crc32`:

- Chunk (opcode 0x06): ``message_start_time u64, message_end_time u64, uncompressed_size u64,
  uncompressed_crc u32, compression string (u32 length), records bytes (u64 length)``; the
  CRC covers the *decompressed* ``records``;
- DataEnd (0x0F): ``data_section_crc u32`` over every byte of the file before the DataEnd
  record (the leading magic included);
- Footer (0x02): ``summary_start u64, summary_offset_start u64, summary_crc u32``; the CRC
  covers every byte from ``summary_start`` up to and including ``summary_offset_start``.

A file is a magic, records of ``opcode u8, length u64, body``, and a closing magic. Every parse
error is one line naming the file and the byte offset; none reads more than one record body
into memory (rosbags closes a chunk at 1 MiB).
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

MAGIC = b'\x89MCAP0\r\n'
OP_FOOTER, OP_CHUNK, OP_METADATA, OP_DATA_END = 0x02, 0x06, 0x0C, 0x0F
_PREFIX = struct.Struct('<BQ')  # opcode, body length
_CHUNK_HEAD = struct.Struct('<QQQII')  # start, end, uncompressed size, crc, compression length
_FOOTER = struct.Struct('<QQI')
_CRC_OFFSET_IN_CHUNK = 24
_BLOCK = 1 << 20


class McapCrcError(ValueError):
    """An mcap file whose structure or checksums are wrong (one line: file, offset, what)."""


@dataclass(frozen=True)
class CrcReport:
    """What :func:`verify_crcs` (or :func:`write_crcs`) found in one mcap file.

    Attributes:
        path: The file.
        chunks: Chunk records in it.
        chunks_without_crc: Chunks whose stored CRC is 0 (not checkable).
        data_crc: True if the DataEnd record carries a data-section CRC (it was checked).
        summary_crc: True if the Footer carries a summary CRC (it was checked).
        metadata: The rosbag2 metadata embedded in the file (``serialized_metadata`` of the
            Metadata record named ``rosbag2``), YAML text, or None; covered by the data CRC.
    """

    path: Path
    chunks: int
    chunks_without_crc: int
    data_crc: bool
    summary_crc: bool
    metadata: str | None = None

    @property
    def complete(self) -> bool:
        """True if every chunk, the data section and the summary were checked."""
        return self.chunks_without_crc == 0 and self.data_crc and self.summary_crc


def _fail(path: Path, offset: int, what: str) -> McapCrcError:
    return McapCrcError(f'{path}: {what} (byte {offset})')


def _read(f: BinaryIO, size: int, path: Path, offset: int, what: str) -> bytes:
    data = f.read(size)
    if len(data) != size:
        raise _fail(path, offset, f'truncated {what}')
    return data


def _crc_of_range(f: BinaryIO, start: int, stop: int) -> int:
    f.seek(start)
    crc, left = 0, stop - start
    while left > 0:
        block = f.read(min(_BLOCK, left))
        if not block:
            break
        crc = zlib.crc32(block, crc)
        left -= len(block)
    return crc


def _decompressed(records: bytes, compression: str, size: int, path: Path,
                  offset: int) -> bytes:
    if compression == '':
        raw = records
    else:
        from rosbags.rosbag2.storage_mcap import DECOMPRESSORS  # zstd and lz4, as rosbags reads

        if compression not in DECOMPRESSORS:
            raise _fail(path, offset, f'chunk compression {compression[:20]!r} is not supported')
        try:
            raw = DECOMPRESSORS[compression](records, size)
        except Exception as exc:  # corrupt compressed data raises library-specific errors
            msg = f'chunk does not decompress ({type(exc).__name__})'
            raise _fail(path, offset, msg) from exc
    if len(raw) != size:
        raise _fail(path, offset, f'chunk holds {len(raw)} bytes, its header says {size}')
    return raw


def _metadata_text(body: bytes) -> tuple[str, str | None]:
    """``(name, serialized_metadata or None)`` of a Metadata record body."""
    name_len = int.from_bytes(body[:4], 'little')
    name = body[4:4 + name_len].decode('utf-8', errors='replace')
    pos = 4 + name_len
    map_len = int.from_bytes(body[pos:pos + 4], 'little')
    pos, stop = pos + 4, min(len(body), pos + 4 + map_len)
    while pos + 4 <= stop:
        key_len = int.from_bytes(body[pos:pos + 4], 'little')
        key = body[pos + 4:pos + 4 + key_len]
        pos += 4 + key_len
        value_len = int.from_bytes(body[pos:pos + 4], 'little')
        value = body[pos + 4:pos + 4 + value_len]
        pos += 4 + value_len
        if key == b'serialized_metadata':
            return name, value.decode('utf-8', errors='replace')
    return name, None


def _check_magic(f: BinaryIO, path: Path) -> int:
    """The size of the open mcap file ``f``, after checking its leading and closing magic."""
    size = f.seek(0, 2)
    f.seek(0)
    if size < 2 * len(MAGIC) or f.read(len(MAGIC)) != MAGIC:
        raise _fail(path, 0, 'not an mcap file (no leading magic)')
    f.seek(size - len(MAGIC))
    if f.read(len(MAGIC)) != MAGIC:
        raise _fail(path, size - len(MAGIC), 'truncated mcap file (no closing magic)')
    return size


def _check_chunk(f: BinaryIO, path: Path, offset: int, length: int, index: int, *,
                 write: bool) -> bool:
    """Check (``write``: fill) the CRC of chunk ``index``, whose record is at ``offset`` and
    whose body of ``length`` bytes ``f`` is positioned at; True if it stores none (0)."""
    body = _read(f, length, path, offset, 'chunk')
    if length < _CHUNK_HEAD.size:
        raise _fail(path, offset, f'chunk {index} is too short')
    start, end, raw_size, stored, comp_len = _CHUNK_HEAD.unpack_from(body)
    pos = _CHUNK_HEAD.size + comp_len
    if pos + 8 > length:
        raise _fail(path, offset, f'chunk {index} is malformed')
    compression = body[_CHUNK_HEAD.size:pos].decode('utf-8', errors='replace')
    rec_len = int.from_bytes(body[pos:pos + 8], 'little')
    if pos + 8 + rec_len > length:
        raise _fail(path, offset, f'chunk {index} is malformed')
    records = body[pos + 8:pos + 8 + rec_len]
    crc = zlib.crc32(_decompressed(records, compression, raw_size, path, offset))
    if write:
        f.seek(offset + _PREFIX.size + _CRC_OFFSET_IN_CHUNK)
        f.write(crc.to_bytes(4, 'little'))
        return False
    if stored == 0:
        return True
    if stored != crc:
        raise _fail(path, offset, f'chunk {index} (messages logged {start}..{end} '
                                  f'ns) fails its CRC check (stored 0x{stored:08x}, '
                                  f'computed 0x{crc:08x})')
    return False


def _check_section(f: BinaryIO, path: Path, at: int, span: tuple[int, int], crc_at: int,
                   stored: int, what: str, *, write: bool) -> bool:
    """Check (``write``: fill at ``crc_at``) the CRC of the bytes ``span`` of section
    ``what``, whose record is at ``at``; whether the section carries one."""
    crc = _crc_of_range(f, *span)
    if write:
        f.seek(crc_at)
        f.write(crc.to_bytes(4, 'little'))
    elif stored and stored != crc:
        raise _fail(path, at, f'{what} fails its CRC check (stored '
                              f'0x{stored:08x}, computed 0x{crc:08x})')
    return write or stored != 0


def _scan(path: Path, *, write: bool) -> CrcReport:
    path = Path(path)
    with path.open('r+b' if write else 'rb') as f:
        size = _check_magic(f, path)
        offset = len(MAGIC)
        chunks = without = 0
        data_end = footer = None
        metadata = None
        while footer is None:
            f.seek(offset)
            opcode, length = _PREFIX.unpack(_read(f, _PREFIX.size, path, offset, 'record'))
            body_at = offset + _PREFIX.size
            if length > size - len(MAGIC) - body_at:
                raise _fail(path, offset, f'record 0x{opcode:02x} of {length} bytes runs past '
                                          'the end of the file')
            if opcode == OP_CHUNK:
                without += _check_chunk(f, path, offset, length, chunks, write=write)
                chunks += 1
            elif opcode == OP_METADATA and data_end is None and length < 1 << 26:
                name, text = _metadata_text(_read(f, length, path, offset, 'metadata'))
                if name == 'rosbag2':
                    metadata = text
            elif opcode == OP_DATA_END:
                if length < 4:
                    raise _fail(path, offset, 'DataEnd record is too short')
                data_end = (offset, int.from_bytes(_read(f, 4, path, offset, 'DataEnd'),
                                                   'little'))
            elif opcode == OP_FOOTER:
                if length < _FOOTER.size:
                    raise _fail(path, offset, 'Footer record is too short')
                footer = (offset, *_FOOTER.unpack(_read(f, _FOOTER.size, path, offset,
                                                        'Footer')))
            offset = body_at + length
        data_crc = summary_crc = False
        if data_end is not None:
            at, stored = data_end
            data_crc = _check_section(f, path, at, (0, at), at + _PREFIX.size, stored,
                                      'data section', write=write)
        at, summary_start, _, stored = footer
        if 0 < summary_start <= at:
            end = at + _PREFIX.size + 16
            summary_crc = _check_section(f, path, at, (summary_start, end), end, stored,
                                         'summary section', write=write)
    return CrcReport(path, chunks, without, data_crc, summary_crc, metadata)


def write_crcs(path: str | Path) -> CrcReport:
    """Fill the chunk, data-section and summary CRCs of mcap file ``path`` in place.

    Raises:
        McapCrcError: If ``path`` is not a well-formed mcap file.
        OSError: If it cannot be read or written.
    """
    return _scan(Path(path), write=True)


def verify_crcs(path: str | Path) -> CrcReport:
    """Check every CRC stored in mcap file ``path`` (a stored 0 means "none": not checked).

    Returns:
        Which checksums were present (see :attr:`CrcReport.complete`).

    Raises:
        McapCrcError: Naming the file, the record and its byte offset, if a CRC does not match
            or the file is not well-formed mcap.
        OSError: If it cannot be read.
    """
    return _scan(Path(path), write=False)
