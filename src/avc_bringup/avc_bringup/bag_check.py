"""Integrity of a bag's MCAP file: chunk CRCs, record lengths, truncation (pure Python, no rclpy).

Why: rosbags' reader trusts what it reads. A bag with 4 KB of random bytes in the middle of its
file read as 991 messages of garbage (frames of 6.5e306 compared by ``--verify``, a third of a
run replayed with exit 0), and a truncated bag failed with "File end magic is invalid" and no
hint of what was lost or how to get the rest back. Every bag command therefore scans the file
first (:func:`scan_mcap`) and refuses a damaged bag in one line naming the damaged time range
(:meth:`McapScan.verdict`), unless asked to use the readable part.

The scan walks the file record by record (MCAP: opcode u8, length u64, body): each chunk's
records are expanded and, when the chunk carries a CRC (the project's recorder writes one since
this check; rosbags' writer wrote 0, "not computed"), the CRC-32 of its uncompressed records is
checked. A record that cannot be parsed (an unknown opcode, a length past the end of the file,
a chunk whose records do not parse or whose CRC differs) is damage; the walk then resumes at
the next chunk the summary section indexes (if the file's end is intact), so one damaged chunk
loses only its own time range. Without a readable summary the rest of the file is lost from
the damage on (a truncated file: the recorder was killed, or the copy is incomplete).

What the scan cannot see: in a chunk without a CRC (a bag written before this check), message
bytes overwritten in place while the records still parse; the verdict of such a file says that
only its structure was checked. Frames missing from a recording (the file intact) are a
separate verdict: :func:`frame_gaps` on the decoded SignalFrame sequences (the bag reader's
``frame_gaps``).
"""

from __future__ import annotations

import io
import itertools
import struct
from dataclasses import dataclass, field
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import CRCValidationError, breakup_chunk

MAGIC = b'\x89MCAP0\r\n'
OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK, OP_CHUNK_INDEX, OP_FOOTER = 3, 4, 5, 6, 8, 2
#: Opcodes of the MCAP specification (0x01-0x0F); anything else means the walk lost its place.
KNOWN_OPCODES = frozenset(range(1, 16))
#: Offset of a chunk's uncompressed_crc from its record start: opcode 1 + length 8 + start,
#: end, uncompressed size 3 x 8.
CHUNK_CRC_OFFSET = 33


@dataclass(frozen=True)
class Damage:
    """One damaged or lost part of the file.

    :param kind: 'crc' (a chunk's CRC differs), 'record' (a record does not parse) or
        'truncated' (the file ends inside a record, or the rest could not be reached).
    :param offset: byte offset in the .mcap where it was found.
    :param start_ns: log time of the first message lost (None: unknown).
    :param end_ns: log time of the last message lost (None: up to the end of the run).
    :param detail: what the parser said.
    """

    kind: str
    offset: int
    start_ns: int | None
    end_ns: int | None
    detail: str


@dataclass
class McapScan:
    """What :func:`scan_mcap` read: the messages of the intact chunks and the damage found."""

    file: Path
    size: int
    chunks: int = 0
    crc_checked: int = 0
    summary: bool = False
    damage: list[Damage] = field(default_factory=list)
    schemas: dict[int, str] = field(default_factory=dict)
    channels: dict[int, tuple[str, int]] = field(default_factory=dict)
    messages: list[tuple[int, int, bytes]] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """No damage found."""
        return not self.damage

    def by_topic(self) -> tuple[dict[str, str], dict[str, list[tuple[int, bytes]]]]:
        """({topic: message type}, {topic: [(log time [ns], raw)]}) of the intact chunks, in
        log-time order (as rosbags' reader gives them; file order among equal times); every
        channel is listed, with or without messages."""
        topics = {topic: self.schemas.get(sid, '') for topic, sid in self.channels.values()}
        messages: dict[str, list[tuple[int, bytes]]] = {t: [] for t in topics}
        for cid, t_ns, raw in self.messages:
            if cid in self.channels:
                messages[self.channels[cid][0]].append((t_ns, raw))
        for msgs in messages.values():
            msgs.sort(key=lambda m: m[0])
        return topics, messages

    def verdict(self, t0_ns: int | None = None) -> str:
        """One line: 'intact (...)' or what is damaged, in seconds of log time from ``t0_ns``
        (default: the first readable message)."""
        if t0_ns is None:
            t0_ns = min((t for _, t, _ in self.messages), default=0)
        if self.ok:
            crc = (f'{self.crc_checked} of {self.chunks} chunk CRCs verified' if self.crc_checked
                   else f'{self.chunks} chunk{"s" if self.chunks != 1 else ""}, no CRCs in '
                   'this file: record structure checked')
            return f'intact ({crc})'
        parts = []
        for d in self.damage:
            a = '?' if d.start_ns is None else f'{(d.start_ns - t0_ns) / 1e9:.3f}'
            b = 'the end' if d.end_ns is None else f'{(d.end_ns - t0_ns) / 1e9:.3f} s'
            what = {'crc': 'chunk CRC mismatch', 'record': 'unreadable record',
                    'truncated': 'truncated'}[d.kind]
            parts.append(f'{what} at byte {d.offset}: messages from {a} s to {b} lost')
        return 'DAMAGED: ' + '; '.join(parts)


def _u64(data: bytes, pos: int) -> int:
    return struct.unpack_from('<Q', data, pos)[0]


def _chunk_index(data: bytes) -> dict[int, tuple[int, int]] | None:
    """{chunk offset: (message start, end time)} from the summary section, or None if the
    file's end (footer, summary) is not intact."""
    if len(data) < 2 * len(MAGIC) + 29 or data[-len(MAGIC):] != MAGIC:
        return None
    footer = len(data) - len(MAGIC) - 29  # opcode 1 + length 8 + 2 x u64 + crc u32
    if data[footer] != OP_FOOTER:
        return None
    summary_start = _u64(data, footer + 9)
    if not 0 < summary_start < footer:
        return None
    out: dict[int, tuple[int, int]] = {}
    pos = summary_start
    try:
        while pos < footer:
            op, length = data[pos], _u64(data, pos + 1)
            if op not in KNOWN_OPCODES or pos + 9 + length > footer:
                return None
            if op == OP_CHUNK_INDEX:
                start, end, offset = struct.unpack_from('<QQQ', data, pos + 9)
                out[offset] = (start, end)
            pos += 9 + length
    except struct.error:
        return None
    return out


def scan_mcap(path: str | Path) -> McapScan:
    """Walk the .mcap file ``path`` (module docstring); never raises for a damaged file.

    :raises OSError: when the file cannot be read at all.
    """
    path = Path(path)
    data = path.read_bytes()
    scan = McapScan(file=path, size=len(data))
    if data[:len(MAGIC)] != MAGIC:
        scan.damage.append(Damage('record', 0, None, None, 'no MCAP magic at the start'))
        return scan
    index = _chunk_index(data)
    scan.summary = index is not None
    resume = sorted(index) if index else []
    last_t: int | None = None
    pos = len(MAGIC)
    end_of_data = len(data) - len(MAGIC)
    while pos < end_of_data:
        problem: tuple[str, str] | None = None
        op = data[pos]
        length = _u64(data, pos + 1) if pos + 9 <= len(data) else None
        if length is None or pos + 9 + length > len(data):
            # past the end: a cut file, or (its end intact) a damaged length field
            problem = (('truncated', 'the file ends inside this record') if index is None
                       else ('record', f'a record length of {length} bytes past the end'))
        elif op not in KNOWN_OPCODES:
            problem = ('record', f'unknown opcode {op:#04x}')
        else:
            body = data[pos + 9:pos + 9 + length]
            try:
                problem, chunk_end = _read_record(scan, op, body, data, pos)
            except Exception as err:  # any parse failure of a record is damage here
                problem, chunk_end = ('record', f'{type(err).__name__}: {err}'), None
            if problem is None and chunk_end is not None:
                last_t = chunk_end
        if problem is None:
            if op == OP_FOOTER:
                break
            pos += 9 + length
            continue
        kind, detail = problem
        span = index.get(pos) if index else None
        nxt = next((o for o in resume if o > pos), None)
        if span is not None:
            start, end = span
        else:
            start = None if last_t is None else last_t + 1
            end = None if nxt is None else index[nxt][0] - 1
        scan.damage.append(Damage(kind, pos, start, end, detail))
        if nxt is None:
            break
        pos = nxt
    return scan


def _read_record(scan: McapScan, op: int, body: bytes, data: bytes,
                 pos: int) -> tuple[tuple[str, str] | None, int | None]:
    """Take one top-level record into ``scan``: ((kind, detail) if it is damaged, else None;
    a chunk's last message time)."""
    stream = ReadDataStream(io.BytesIO(body))
    if op == OP_SCHEMA:
        _take(scan, Schema.read(stream))
    elif op == OP_CHANNEL:
        _take(scan, Channel.read(stream))
    elif op == OP_MESSAGE:
        _take(scan, Message.read(stream, len(body)))
    elif op == OP_CHUNK:
        scan.chunks += 1
        chunk = Chunk.read(stream)
        crc = struct.unpack_from('<I', data, pos + CHUNK_CRC_OFFSET)[0]
        try:
            records = breakup_chunk(chunk, validate_crc=bool(crc))
        except CRCValidationError as err:
            return ('crc', str(err)), None
        scan.crc_checked += bool(crc)
        for rec in records:
            _take(scan, rec)
        return None, chunk.message_end_time
    return None, None


def _take(scan: McapScan, rec: object) -> None:
    """A schema, channel or message record (at the top level or inside a chunk) into scan."""
    if isinstance(rec, Schema):
        scan.schemas[rec.id] = rec.name
    elif isinstance(rec, Channel):
        scan.channels[rec.id] = (rec.topic, rec.schema_id)
    elif isinstance(rec, Message):
        scan.messages.append((rec.channel_id, rec.log_time, bytes(rec.data)))


def frame_gaps(first_samples: list[int], frame: int) -> list[tuple[int, int]]:
    """Missing frames of one SignalFrame topic whose frames start every ``frame`` samples:
    [(first missing sample, frames missing)] in recorded order. A start that repeats or goes
    back counts as a gap of 0 frames at that sample (the sequence itself is broken)."""
    out: list[tuple[int, int]] = []
    for a, b in itertools.pairwise(first_samples):
        if b <= a:
            out.append((b, 0))
        elif b - a != frame:
            out.append((a + frame, (b - a) // frame - 1))
    return out


__all__ = ['Damage', 'McapScan', 'frame_gaps', 'scan_mcap']
