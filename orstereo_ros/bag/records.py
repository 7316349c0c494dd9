"""MCAP record framing: constants, strict chunk parsing, and the search for intact chunk
records in damaged bytes (what a scan resynchronises on)."""

from __future__ import annotations

import io
import struct

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import get_chunk_data_stream

MAGIC = b'\x89MCAP0\r\n'
OPCODES = frozenset(int(op) for op in Opcode)
USER_OPCODES = 0x80  # 0x80..0xff are user records, which readers skip
FOOTER_RECORD = 9 + 8 + 8 + 4  # opcode, length, summary_start, summary_offset_start, crc
FOOTER_HEAD = bytes([Opcode.FOOTER]) + (FOOTER_RECORD - 9).to_bytes(8, 'little')
SUMMARY_OPCODES = frozenset({Opcode.SCHEMA, Opcode.CHANNEL, Opcode.STATISTICS, Opcode.CHUNK_INDEX,
                             Opcode.ATTACHMENT_INDEX, Opcode.METADATA_INDEX,
                             Opcode.SUMMARY_OFFSET, Opcode.FOOTER})
CHUNK_HEAD = 9 + 40 + 32  # record head, chunk fields and a compression name of <= 32 bytes
_MESSAGE_HEAD = 2 + 4 + 8 + 8  # channel id, sequence, log time, publish time


class ExactStream(ReadDataStream):
    """A ReadDataStream that raises on a short read (a field running past its record)."""

    def read(self, length: int) -> bytes:
        data = super().read(length) if length >= 0 else b''
        if len(data) != length:
            raise ValueError(f'a field of {length} bytes runs past the end of its record')
        return data


def opcode_name(opcode: int) -> str:
    """The record name of an opcode ('CHUNK'), or 'opcode-0x..' for one MCAP does not define."""
    try:
        return Opcode(opcode).name
    except ValueError:
        return f'opcode-{opcode:#x}'


def parse_definition(opcode: int, body: bytes) -> Schema | Channel | None:
    """The SCHEMA or CHANNEL record of this body when its fields fill it exactly, else None
    (they fill less). Raises (struct, UTF-8, ValueError) when they do not parse."""
    stream = ExactStream(io.BytesIO(body))
    record = (Schema if opcode == Opcode.SCHEMA else Channel).read(stream)
    return record if stream.count == len(body) else None


def parse_chunk(body: bytes) -> list[Schema | Channel | Message]:
    """The records of a CHUNK record body, strictly: ValueError (or the decompressor's or CRC
    check's error) unless its records fill the uncompressed data exactly. A chunk without a
    CRC (0) must also decompress to its uncompressed_size and hold only SCHEMA, CHANNEL and
    MESSAGE records."""
    chunk = Chunk.read(ExactStream(io.BytesIO(body)))
    data_stream, size = get_chunk_data_stream(chunk, validate_crc=True)
    unchecked = chunk.uncompressed_crc == 0
    if unchecked and size != chunk.uncompressed_size:
        raise ValueError(f'{size} bytes uncompressed, {chunk.uncompressed_size} expected (the '
                         f'chunk has no CRC)')
    data = data_stream.read(size)
    records: list[Schema | Channel | Message] = []
    start = 0
    while start < size:
        opcode, length = struct.unpack_from('<BQ', data, start)
        start, end = start + 9, start + 9 + length
        if end > size or (opcode == Opcode.MESSAGE and length < _MESSAGE_HEAD):
            raise ValueError(f'a {opcode_name(opcode)} record of {length} bytes at {start - 9} '
                             f'does not fit in the chunk ({size} bytes)')
        if opcode == Opcode.MESSAGE:
            channel_id, sequence, log_time, publish_time = struct.unpack_from('<HIQQ', data,
                                                                              start)
            records.append(Message(channel_id=channel_id, sequence=sequence, log_time=log_time,
                                   publish_time=publish_time,
                                   data=data[start + _MESSAGE_HEAD:end]))
        elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
            definition = parse_definition(opcode, data[start:end])
            if definition is None:
                raise ValueError(f'a {opcode_name(opcode)} record of {length} bytes at '
                                 f'{start - 9} does not match its fields')
            records.append(definition)
        elif unchecked:
            raise ValueError(f'a {opcode_name(opcode)} record (the chunk has no CRC)')
        start = end
    return records


def salvage_definitions(body: bytes) -> list[Schema | Channel]:
    """The SCHEMA and CHANNEL records at the start of a CHUNK body that fails `parse_chunk`
    (a CRC mismatch, a corrupt message further on), read up to the first record that does not
    parse. A writer puts a channel's definition in the chunk of its first message, so without
    this one damaged chunk would lose every later message of its channels. Nothing comes of
    a compressed chunk whose data no longer decompresses."""
    try:
        chunk = Chunk.read(ExactStream(io.BytesIO(body)))
        data_stream, size = get_chunk_data_stream(chunk, validate_crc=False)
        data = data_stream.read(size)
    except Exception:  # noqa: BLE001  (fields that do not parse: nothing to salvage)
        return []
    records: list[Schema | Channel] = []
    start = 0
    while start + 9 <= len(data):
        opcode, length = struct.unpack_from('<BQ', data, start)
        end = start + 9 + length
        if end > len(data):
            break
        if opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
            try:
                record = parse_definition(opcode, data[start + 9:end])
            except Exception:  # noqa: BLE001  (struct/utf-8 errors: damage starts here)
                break
            if record is None:
                break
            records.append(record)
        elif opcode != Opcode.MESSAGE:
            break
        start = end
    return records


def chunk_framed(body: bytes, length: int) -> bool:
    """Whether a CHUNK body of `length` bytes (body: at least its first 72, if it has as many)
    is exactly its fields: the compression name and the records' length add up to it."""
    if length < 40 or len(body) < 32:
        return False
    name = int.from_bytes(body[28:32], 'little')
    if name > 32 or len(body) < 40 + name:
        return False
    return 40 + name + int.from_bytes(body[32 + name:40 + name], 'little') == length


def _field(a: np.ndarray, offsets: np.ndarray, size: int) -> np.ndarray:
    """Little-endian unsigned fields of `size` bytes at `offsets` of the byte array a."""
    value = np.zeros(len(offsets), np.uint64)
    for k in range(size):
        value |= a[offsets + k].astype(np.uint64) << np.uint64(8 * k)
    return value


def framed_chunks(block: bytes, limit: int, room: int) -> list[int]:
    """Offsets i < limit in block where a CHUNK record that fits in `room` bytes (those from
    the block's start to the end of the file) and frames its length could start: its opcode,
    and fields that pass `chunk_framed`. Vectorised: no Python loop per byte."""
    a = np.frombuffer(block + bytes(CHUNK_HEAD), np.uint8)  # padded: every head is whole
    at = np.flatnonzero(a[:limit] == Opcode.CHUNK)
    length = _field(a, at + 1, 8)
    keep = (length >= 40) & (length <= np.uint64(room))
    at, length = at[keep], length[keep]
    name = _field(a, at + 37, 4)
    keep = name <= 32
    at, length, name = at[keep], length[keep], name[keep]
    records = _field(a, at + 41 + name.astype(np.int64), 8)
    return at[records + name + np.uint64(40) == length].tolist()


def _fitting(a: np.ndarray, limit: int, room: int, opcode: int, min_length: int) -> np.ndarray:
    """Offsets i < limit in the padded byte array a of records with this opcode whose length
    is at least min_length and fits in room - i - 9 bytes."""
    at = np.flatnonzero(a[:limit] == opcode)
    length = _field(a, at + 1, 8)
    keep = (length >= min_length) & (length <= np.uint64(room))
    at, length = at[keep], length[keep]
    return at[length.astype(np.int64) <= room - at - 9]


def framed_messages(block: bytes, limit: int, room: int, channels: set[int]) -> list[int]:
    """Offsets i < limit in block where a standalone MESSAGE record that fits in `room` bytes
    (from the block's start to the end of the file) on one of `channels` could start: its
    opcode, a length that holds the message fields and fits, a known channel id. Vectorised
    like `framed_chunks`; the caller checks the records after each one."""
    if not channels:
        return []
    a = np.frombuffer(block + bytes(9 + _MESSAGE_HEAD), np.uint8)
    at = _fitting(a, limit, room, Opcode.MESSAGE, _MESSAGE_HEAD)
    channel = _field(a, at + 9, 2)
    return at[np.isin(channel, np.array(sorted(channels), np.uint64))].tolist()


def framed_definitions(block: bytes, limit: int, room: int) -> list[int]:
    """Offsets i < limit in block where a standalone SCHEMA or CHANNEL record that fits in
    `room` bytes could start (its opcode, a length that holds its fixed fields); the caller
    parses each one."""
    a = np.frombuffer(block + bytes(9), np.uint8)
    return sorted(_fitting(a, limit, room, Opcode.SCHEMA, 14).tolist()
                  + _fitting(a, limit, room, Opcode.CHANNEL, 16).tolist())
