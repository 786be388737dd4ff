"""A checking MCAP scanner (pure: no rclpy): every record's framing, every chunk's CRC, resynchronisation
after damage, and a report of what was skipped.

The mcap library's stream reader stops at the first bad byte, so a bag with one damaged chunk in the
middle would lose everything after it, and a cut file and a corrupt one look the same. This scanner
walks the file record by record (opcode, length, content) and checks

- the framing: a known opcode, a length inside the file, the internal lengths of chunk and
  message-index records adding up to the record's length;
- each chunk: compression known, decompressed size and CRC-32 of the uncompressed records as the chunk
  header says (``uncompressed_crc``; 0 = not set), and the records inside it;
- the data section's CRC (``DataEnd``) and the summary's CRC (``Footer``) when they are set;
- the header (``ros2`` profile expected).

A record that fails is *corruption* when valid records follow it (the scanner searches forward for
the next chunk whose framing and CRC check, and carries on from there), *truncation* when the file
ends inside it (a killed writer). Messages lost with a damaged chunk are counted from the chunk's
message-index records (written right after each chunk) when those survived, else from the summary's
statistics, else they are unknown (a cut tail). Schemas and channels whose records were lost are taken
from the summary when it is intact.

:func:`scan` yields the data records in file order; its :class:`ScanReport` says what was skipped.
"""

from __future__ import annotations

import mmap
import os
import struct
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.records import Channel, Schema

MAGIC = b'\x89MCAP0\r\n'
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK, OP_MESSAGE_INDEX = 1, 2, 3, 4, 5, 6, 7
OP_METADATA, OP_DATA_END = 0x0C, 0x0F
KNOWN_OPCODES = frozenset(range(0x01, 0x10))
_U16, _U32, _U64 = struct.Struct('<H'), struct.Struct('<I'), struct.Struct('<Q')
_CHUNK_HEAD = struct.Struct('<QQQII')  # start, end, uncompressed size, uncompressed crc, compression len
_MSG_HEAD = struct.Struct('<HIQQ')     # channel id, sequence, log time, publish time
#: rebuilds a channel whose record was lost: channel id -> (Channel, Schema) or None
ChannelFallback = Callable[[int], 'tuple[Channel, Schema] | None']
_FOOTER_LEN = 1 + 8 + 20 + len(MAGIC)  # footer record + closing magic
_DATA_END_HEAD = b'\x0f' + _U64.pack(4)  # a DataEnd record's opcode and length


@dataclass
class Damage:
    """One skipped region of a file."""

    kind: str                      #: ``corrupt`` (valid data follows) or ``truncated`` (the file ends)
    offset: int                    #: first byte skipped
    end: int                       #: first byte after the region
    reason: str                    #: what failed (CRC mismatch, invalid opcode, zstd error ...)
    chunks: int = 0                #: chunks lost in the region (0 when none could be framed)
    messages: int | None = None    #: messages lost, when the message indexes tell; None = unknown
    log_time: tuple[int, int] | None = None  #: [ns] log-time range of the lost chunks, when known

    def text(self) -> str:
        what = f'{self.chunks} chunk{"s" if self.chunks != 1 else ""}' if self.chunks else 'no complete chunk'
        msgs = f'{self.messages} messages' if self.messages is not None else 'an unknown number of messages'
        t = ''
        if self.log_time:
            t = f', log time {self.log_time[0] * 1e-9:.3f}-{self.log_time[1] * 1e-9:.3f} s'
        return (f'{self.kind} at bytes {self.offset}-{self.end} ({self.end - self.offset} bytes, {what}, '
                f'{msgs}{t}): {self.reason}')


@dataclass
class ScanReport:
    """What a scan of one MCAP file found: damaged regions (skipped) and other problems (notes)."""

    path: str
    size: int = 0
    damages: list[Damage] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)   #: problems that lost no message (summary, header ...)
    chunks: int = 0                                   #: intact chunks read
    messages: int = 0                                 #: messages read
    unknown_channel_messages: int = 0                 #: messages skipped: their channel record was lost
    summary_ok: bool = False                          #: footer and summary present and their CRC checks
    expected_messages: int | None = None              #: from the summary statistics, when intact
    profile: str | None = None
    unfinished: bool = False                          #: no data-end record: the writer did not finish
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)  #: MCAP metadata records by name

    @property
    def truncated(self) -> bool:
        return any(d.kind == 'truncated' for d in self.damages)

    @property
    def corrupt(self) -> bool:
        return any(d.kind == 'corrupt' for d in self.damages)

    @property
    def finalised(self) -> bool:
        """The writer finished the file (data end, summary) and nothing is damaged."""
        return not self.unfinished and not self.damaged and self.summary_ok

    @property
    def damaged(self) -> bool:
        """True when anything was skipped (corruption, truncation or orphaned messages)."""
        return bool(self.damages) or self.unknown_channel_messages > 0

    @property
    def skipped_bytes(self) -> int:
        return sum(d.end - d.offset for d in self.damages)

    @property
    def lost_messages(self) -> int | None:
        """Messages known to be lost (None when some loss cannot be counted)."""
        if self.expected_messages is not None:
            return max(self.expected_messages - self.messages, 0)
        if any(d.messages is None and (d.chunks or d.kind == 'truncated') for d in self.damages):
            return None
        return sum(d.messages or 0 for d in self.damages) + self.unknown_channel_messages

    def text(self) -> str:
        """A human summary: one line when intact, else one line per damaged region."""
        notes = [f'  note: {n}' for n in self.notes]
        if self.unfinished:
            notes.append('  note: not finalised (no summary: the writer was killed or is still writing)')
        if not self.damaged:
            head = f'{self.path}: intact ({self.chunks} chunks, {self.messages} messages)'
            return '\n'.join([head] + notes)
        lost = self.lost_messages
        kinds = ' and '.join(k for k, on in (('corrupt', self.corrupt), ('truncated', self.truncated)) if on)
        head = (f'{self.path}: {kinds or "damaged"}: {self.skipped_bytes} of {self.size} bytes skipped, '
                f'{"an unknown number of" if lost is None else lost} messages lost; '
                f'{self.messages} messages in {self.chunks} intact chunks read')
        lines = [head] + [f'  {d.text()}' for d in self.damages]
        if self.unknown_channel_messages:
            lines.append(f'  {self.unknown_channel_messages} messages skipped: their channel record was in a '
                         'damaged chunk and the summary does not have it')
        return '\n'.join(lines + notes)


class _Buffer:
    """The file's bytes (memory-mapped; empty files as b'')."""

    def __init__(self, path: Path) -> None:
        self._fh = open(path, 'rb')  # noqa: SIM115 - closed in close()
        self.size = os.fstat(self._fh.fileno()).st_size
        self.data: Any = mmap.mmap(self._fh.fileno(), 0, access=mmap.ACCESS_READ) if self.size else b''

    def close(self) -> None:
        if isinstance(self.data, mmap.mmap):
            self.data.close()
        self._fh.close()


def _string(buf: Any, pos: int, end: int) -> tuple[str, int]:
    n = _U32.unpack_from(buf, pos)[0]
    if pos + 4 + n > end:
        raise ValueError('string runs past its record')
    return bytes(buf[pos + 4:pos + 4 + n]).decode(), pos + 4 + n


def _chunk_frame(buf: Any, pos: int, size: int) -> tuple[int, int, int, int, str, int, int] | None:
    """Header fields of a chunk record at ``pos`` if its framing is consistent, else None:
    (record end, start time, end time, uncompressed size, crc, compression, data offset)."""
    if pos + 9 + _CHUNK_HEAD.size > size:
        return None
    length = _U64.unpack_from(buf, pos + 1)[0]
    end = pos + 9 + length
    if end > size or length < _CHUNK_HEAD.size + 8:
        return None
    t0, t1, usize, crc, clen = _CHUNK_HEAD.unpack_from(buf, pos + 9)
    p = pos + 9 + _CHUNK_HEAD.size
    if clen > 8 or p + clen + 8 > end:
        return None
    comp = bytes(buf[p:p + clen])
    if comp not in (b'', b'zstd', b'lz4'):
        return None
    dlen = _U64.unpack_from(buf, p + clen)[0]
    if p + clen + 8 + dlen != end or t1 < t0 or usize > 1 << 34:
        return None
    return end, t0, t1, usize, crc, comp.decode(), p + clen + 8


def _decompress(comp: str, data: bytes, usize: int) -> bytes:
    if comp == 'zstd':
        import zstandard

        return zstandard.ZstdDecompressor().decompress(data, max_output_size=usize)
    if comp == 'lz4':
        import lz4.frame

        return lz4.frame.decompress(data)
    return data


def _chunk_records(buf: Any, pos: int, size: int) -> tuple[bytes | None, str, tuple]:
    """The uncompressed records of the chunk at ``pos`` (None and the reason if it is damaged)."""
    frame = _chunk_frame(buf, pos, size)
    if frame is None:
        return None, 'chunk framing is inconsistent', ()
    end, t0, t1, usize, crc, comp, dpos = frame
    try:
        data = _decompress(comp, bytes(buf[dpos:end]), usize)
    except Exception as exc:  # noqa: BLE001 - zstd/lz4 raise their own error types on bad input
        return None, f'{comp} decompression failed ({exc})', frame
    if len(data) != usize:
        return None, f'decompressed to {len(data)} bytes, the chunk header says {usize}', frame
    if crc and zlib.crc32(data) != crc:
        return None, f'chunk CRC mismatch (stored {crc:#010x}, computed {zlib.crc32(data):#010x})', frame
    return data, '', frame


def _message_index_count(buf: Any, pos: int, size: int) -> int | None:
    """Entries of a message-index record at ``pos`` (None if its framing is wrong)."""
    if pos + 9 + 6 > size:
        return None
    length = _U64.unpack_from(buf, pos + 1)[0]
    if pos + 9 + length > size or length < 6:
        return None
    n = _U32.unpack_from(buf, pos + 9 + 2)[0]
    return n // 16 if n % 16 == 0 and 6 + n == length else None


class _Scanner:
    """State of one scan: schemas/channels seen, the report, the damaged chunk being accounted."""

    def __init__(self, path: Path, buf: _Buffer, report: ScanReport,
                 fallback: ChannelFallback | None) -> None:
        self.path, self.buf, self.size = path, buf.data, buf.size
        self.report = report
        report.size = self.size
        self.fallback = fallback
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.summary_schemas: dict[int, Schema] = {}
        self.summary_channels: dict[int, Channel] = {}
        self.in_summary = False
        self._open_damage: Damage | None = None  #: the last damaged chunk, counting its message indexes
        self.data_end = self.size  #: where the summary starts (from an intact footer)
        self._no_summary = False

    # -- records inside a chunk or at top level
    def _inner(self, data: Any, base: int) -> Iterator[Any]:
        pos, n = 0, len(data)
        while pos < n:
            if pos + 9 > n:
                raise ValueError(f'record header cut at byte {base + pos}')
            op = data[pos]
            length = _U64.unpack_from(data, pos + 1)[0]
            end = pos + 9 + length
            if op not in KNOWN_OPCODES or end > n:
                raise ValueError(f'invalid record (opcode {op:#04x}, length {length}) at byte {base + pos}')
            yield from self._record(op, data, pos + 9, end)
            pos = end

    def _record(self, op: int, data: Any, pos: int, end: int) -> Iterator[Any]:
        if op == OP_MESSAGE:
            ch, _seq, log_time, pub_time = _MSG_HEAD.unpack_from(data, pos)
            yield ('message', ch, log_time, pub_time, bytes(data[pos + _MSG_HEAD.size:end]))
        elif op == OP_SCHEMA:
            sid = _U16.unpack_from(data, pos)[0]
            name, p = _string(data, pos + 2, end)
            enc, p = _string(data, p, end)
            n = _U32.unpack_from(data, p)[0]
            if p + 4 + n != end:
                raise ValueError('schema data length does not match its record')
            sch = Schema(id=sid, name=name, encoding=enc, data=bytes(data[p + 4:end]))
            (self.summary_schemas if self.in_summary else self.schemas)[sid] = sch
            if not self.in_summary:
                yield ('schema', sch)
        elif op == OP_CHANNEL:
            cid, sid = struct.unpack_from('<HH', data, pos)
            topic, p = _string(data, pos + 4, end)
            enc, p = _string(data, p, end)
            meta, p = self._map(data, p, end)
            ch = Channel(id=cid, schema_id=sid, topic=topic, message_encoding=enc, metadata=meta)
            (self.summary_channels if self.in_summary else self.channels)[cid] = ch
            if not self.in_summary:
                yield ('channel', ch)
        elif op == OP_METADATA:
            name, p = _string(data, pos, end)
            self.report.metadata[name], _ = self._map(data, p, end)

    @staticmethod
    def _map(data: Any, p: int, end: int) -> tuple[dict[str, str], int]:
        n = _U32.unpack_from(data, p)[0]
        stop = p + 4 + n
        if stop > end:
            raise ValueError('map runs past its record')
        out, p = {}, p + 4
        while p < stop:
            k, p = _string(data, p, stop)
            v, p = _string(data, p, stop)
            out[k] = v
        return out, p

    # -- the file
    def _header(self) -> int:
        buf, size = self.buf, self.size
        if size == 0:
            raise ValueError('the file is empty (0 bytes): nothing was recorded')
        if bytes(buf[:len(MAGIC)]) != MAGIC[:min(size, len(MAGIC))]:
            if size > 9 and buf[8] == OP_HEADER:
                self.report.notes.append(f'the file magic is damaged ({bytes(buf[:8])!r}); read anyway')
            else:
                raise ValueError(f'not an MCAP file (starts with {bytes(buf[:8])!r}, expected {MAGIC!r})')
        if size < len(MAGIC) + 9:
            self.report.damages.append(Damage('truncated', min(size, len(MAGIC)), size,
                                              'the file ends inside the MCAP header'))
            return size
        pos = len(MAGIC)
        if buf[pos] != OP_HEADER:
            return pos  # the main loop reports it
        length = _U64.unpack_from(buf, pos + 1)[0]
        try:
            self.report.profile, _ = _string(buf, pos + 9, min(pos + 9 + length, size))
        except (ValueError, struct.error, UnicodeDecodeError):
            self.report.notes.append('the MCAP header record is damaged (profile unreadable)')
            return pos
        if self.report.profile != 'ros2':
            self.report.notes.append(f'MCAP profile is {self.report.profile!r}, not ros2')
        return pos

    def _summary(self) -> None:
        """Read the footer and, if its CRC checks, the summary (schemas, channels, statistics)."""
        buf, size = self.buf, self.size
        if size < len(MAGIC) + _FOOTER_LEN or bytes(buf[size - len(MAGIC):]) != MAGIC:
            self._no_summary = True
            return
        fpos = size - _FOOTER_LEN
        if buf[fpos] != OP_FOOTER or _U64.unpack_from(buf, fpos + 1)[0] != 20:
            self.report.notes.append('the footer is damaged: summary ignored')
            return
        start, _offsets, crc = struct.unpack_from('<QQI', buf, fpos + 9)
        if start == 0:
            return
        if not len(MAGIC) <= start <= fpos:
            self.report.notes.append('the footer points outside the file: summary ignored')
            return
        if crc and zlib.crc32(buf[start:fpos + 9 + 16]) != crc:
            self.report.notes.append('summary CRC mismatch: summary ignored (the data section is read as is)')
            return
        self.in_summary = True
        try:
            pos = self.data_end = start
            while pos < fpos:
                op, length = buf[pos], _U64.unpack_from(buf, pos + 1)[0]
                end = pos + 9 + length
                if op == 0x0B and length >= 42:  # statistics: message count first
                    self.report.expected_messages = _U64.unpack_from(buf, pos + 9)[0]
                list(self._record(op, buf, pos + 9, end))
                pos = end
            self.report.summary_ok = True
        except (ValueError, struct.error, UnicodeDecodeError) as exc:
            self.report.notes.append(f'the summary is unreadable ({exc}): ignored')
            self.report.expected_messages = None
            self.data_end = self.size
        finally:
            self.in_summary = False

    def _resync(self, start: int) -> int | None:
        """The next offset >= start where a chunk checks (framing and CRC) or the data section ends."""
        buf, size = self.buf, self.size
        pos = start
        while True:
            hits = [p for p in (buf.find(b'\x06', pos), buf.find(_DATA_END_HEAD, pos)) if p >= 0]
            if not hits:
                return None
            p = min(hits)
            if buf[p] == OP_DATA_END:
                return p
            if _chunk_frame(buf, p, size) is not None and _chunk_records(buf, p, size)[0] is not None:
                return p
            pos = p + 1

    def _damage(self, kind: str, pos: int, end: int, reason: str, times: tuple[int, int] | None = None,
                chunks: int = 0) -> Damage:
        counted = chunks and kind == 'corrupt'  # its message indexes follow it and are counted
        d = Damage(kind, pos, end, reason, chunks=chunks, messages=0 if counted else None, log_time=times)
        self.report.damages.append(d)
        return d

    def _frame_ok(self, op: int, pos: int, end: int) -> bool:
        """A record's framing is believable: known opcode, inside the file, its own internal lengths add up
        (chunks, message indexes) and a record (or the closing magic) starts right after it."""
        buf, size = self.buf, self.size
        if op not in KNOWN_OPCODES or end > size:
            return False
        if op == OP_CHUNK and _chunk_frame(buf, pos, size) is None:
            return False
        if op == OP_MESSAGE_INDEX and _message_index_count(buf, pos, size) is None:
            return False
        closing = size - end == len(MAGIC) and bytes(buf[end:]) == MAGIC
        return end == size or buf[end] in KNOWN_OPCODES or closing

    def records(self) -> Iterator[tuple]:
        """Data records in file order: ('schema', Schema), ('channel', Channel),
        ('message', channel_id, log_time, publish_time, data); ('orphan', ...) for a message whose
        channel is unknown (its record was lost)."""
        self._summary()
        pos = self._header()
        buf, size = self.buf, self.size
        while pos < size:
            if pos >= self.data_end or (size - pos == len(MAGIC) and bytes(buf[pos:]) == MAGIC):
                return
            if pos + 9 > size:
                self._damage('truncated', pos, size, 'the file ends inside a record header')
                return
            op = buf[pos]
            end = pos + 9 + _U64.unpack_from(buf, pos + 1)[0]
            if not self._frame_ok(op, pos, end):
                pos = self._bad_frame(pos, op, end)
                if pos is None:
                    return
                continue
            if op == OP_DATA_END:
                self._check_data_crc(pos)
                if self._no_summary:
                    self.report.notes.append('the summary or footer after the data is missing or cut (no '
                                             'message lost)')
                return  # the summary follows (read from the footer)
            yield from self._data_record(op, pos, end)
            pos = end
        self.report.unfinished = True  # no DataEnd: the writer never finished (killed), nothing cut

    def _data_record(self, op: int, pos: int, end: int) -> Iterator[tuple]:
        if op == OP_CHUNK:
            yield from self._chunk(pos, end)
        elif op == OP_MESSAGE_INDEX:
            self._count_index(pos)
        elif op in (OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_METADATA):  # outside chunks
            self._open_damage = None
            try:
                got = list(self._record(op, self.buf, pos + 9, end))
            except (ValueError, struct.error, UnicodeDecodeError) as exc:
                self._damage('corrupt', pos, end, f'unreadable {_opname(op)} record ({exc})')
                got = []
            for r in got:
                yield self._count(r)

    def _bad_frame(self, pos: int, op: int, end: int) -> int | None:
        """Invalid framing at ``pos``: resynchronise on the next valid chunk (corruption) or stop
        (truncation: the record runs past the end of the file and nothing valid follows). Returns the
        position to go on from, or None."""
        self._open_damage = None
        nxt = self._resync(pos + 1)
        if nxt is not None:
            self._damage('corrupt', pos, nxt, f'invalid {_opname(op)} record framing at byte {pos}; '
                         f'resynchronised on the next valid record at byte {nxt}')
            return nxt
        if op in KNOWN_OPCODES and end > self.size:
            times = None
            if op == OP_CHUNK and pos + 9 + 16 <= self.size:
                times = struct.unpack_from('<QQ', self.buf, pos + 9)
            self._damage('truncated', pos, self.size, f'the file ends inside a {_opname(op)} record '
                         f'({self.size - pos} of {end - pos} bytes)', times, chunks=int(op == OP_CHUNK))
        else:
            self._damage('corrupt', pos, self.size, f'invalid record (opcode {op:#04x}) at byte {pos} and '
                         'no valid record after it')
        return None

    def _chunk(self, pos: int, end: int) -> Iterator[tuple]:
        data, reason, frame = _chunk_records(self.buf, pos, self.size)
        times = (frame[1], frame[2]) if frame else None
        if data is None:
            self._open_damage = self._damage('corrupt', pos, end, reason, times, chunks=1)
            return
        self._open_damage = None
        try:
            got = list(self._inner(data, pos))
        except (ValueError, struct.error, UnicodeDecodeError) as exc:  # CRC ok but bad content: writer bug
            self._open_damage = self._damage('corrupt', pos, end, f'chunk content unreadable ({exc})', times,
                                             chunks=1)
            return
        self.report.chunks += 1
        for r in got:
            yield self._count(r)

    def _count(self, r: tuple) -> tuple:
        if r[0] != 'message':
            return r
        cid = r[1]
        if cid not in self.channels:  # its channel record was lost: the summary's, else the fallback's
            self._recover_channel(cid)
        if cid not in self.channels:
            self.report.unknown_channel_messages += 1
            return ('orphan',) + r[1:]
        self.report.messages += 1
        return r

    def _recover_channel(self, cid: int) -> None:
        if cid in self.summary_channels:
            ch = self.channels[cid] = self.summary_channels[cid]
            if ch.schema_id not in self.schemas and ch.schema_id in self.summary_schemas:
                self.schemas[ch.schema_id] = self.summary_schemas[ch.schema_id]
            return
        got = self.fallback(cid) if self.fallback is not None else None
        if got is not None:
            ch, sch = got
            self.channels[cid] = ch
            self.schemas.setdefault(ch.schema_id, sch)
            self.report.notes.append(f'channel {cid} ({ch.topic}) rebuilt from the bag metadata: its record '
                                     'was in a damaged chunk')

    def _count_index(self, pos: int) -> None:
        d = self._open_damage
        if d is None or d.messages is None:
            return
        n = _message_index_count(self.buf, pos, self.size)
        if n is None:
            d.messages = None
            self._open_damage = None
        else:
            d.messages += n

    def _check_data_crc(self, pos: int) -> None:
        crc = _U32.unpack_from(self.buf, pos + 9)[0] if pos + 13 <= self.size else 0
        if crc and not self.report.damages and zlib.crc32(self.buf[:pos]) != crc:
            self.report.notes.append('data section CRC mismatch outside the chunks (every chunk checked, '
                                     'no message lost)')


def _opname(op: int) -> str:
    names = {OP_CHUNK: 'chunk', OP_MESSAGE_INDEX: 'message index', OP_MESSAGE: 'message', OP_SCHEMA: 'schema',
             OP_CHANNEL: 'channel', OP_METADATA: 'metadata', OP_DATA_END: 'data end', OP_HEADER: 'header',
             OP_FOOTER: 'footer'}
    return names.get(op, f'{op:#04x}')


class McapScan:
    """One checking pass over an MCAP file: :meth:`records` yields its data records; meanwhile
    :attr:`report` says what was skipped and :attr:`schemas` / :attr:`channels` hold what was found
    (including those recovered from the summary, or from ``fallback(channel_id) -> (Channel, Schema)``
    when the summary is lost too)."""

    def __init__(self, path: str | os.PathLike, fallback: ChannelFallback | None = None) -> None:
        self.path = Path(path)
        self.fallback = fallback
        self.report = ScanReport(str(self.path))
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}

    def records(self) -> Iterator[tuple]:
        """See :meth:`_Scanner.records`. Raises ValueError for a file that is not MCAP at all (empty,
        wrong magic and no header record)."""
        buf = _Buffer(self.path)
        try:
            self.report = ScanReport(str(self.path))
            sc = _Scanner(self.path, buf, self.report, self.fallback)
            self.schemas, self.channels = sc.schemas, sc.channels
            yield from sc.records()
        finally:
            buf.close()
