"""rosbag2/MCAP bags: writer, readers and crash recovery (pure: no rclpy needed except to serialise
message objects).

A bag is a rosbag2 folder ``NAME/`` holding ``metadata.yaml`` (rosbag2 metadata version 9, the one
Jazzy/Kilted write) and ``NAME_0.mcap`` (profile ``ros2``, one ``ros2msg`` schema per type with the
full .msg text and its dependencies as rosbag2 writes it, ``cdr`` messages, one channel per topic,
zstd-compressed chunks). The QoS written to ``metadata.yaml`` and to each MCAP channel's
``offered_qos_profiles`` come from the same :class:`QosSpec`, so readers that match them (rosbags)
see the messages.

Crash safety: a chunk is closed and handed to the OS when it holds ``chunk_size`` bytes or when its
first message is ``chunk_interval`` seconds old, whichever comes first. A SIGKILLed writer therefore
loses at most the open chunk (at most ``chunk_interval`` s of data, 0.5 s by default); a power loss
can lose what the OS had not written yet unless ``fsync=True``. ``metadata.yaml`` is written when
the bag opens and whenever a topic is added, so a killed bag's folder is complete enough to open;
:func:`recover` rewrites it into a finalised bag with summary and exact counts.

Typical use::

    with BagWriter('runs/episode1', {'/ehss/valve_command': ('ehss_msgs/msg/ValveCommand', None)}) as bag:
        bag.write('/ehss/valve_command', msg, t_ns)
    for m in BagReader('runs/episode1').messages():
        ...
"""

from __future__ import annotations

import errno
import importlib
import json
import os
import re
import struct
import time
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import yaml
from mcap.records import Channel, Schema
from mcap.writer import CompressionType, Writer

from ehss_record.scan import MAGIC, McapScan, ScanReport

METADATA_VERSION = 9
ROS_DISTRO = 'kilted'
CHUNK_SIZE = 1 << 20  #: bytes (uncompressed) after which a chunk is closed
CHUNK_INTERVAL = 0.5  #: seconds after which an open chunk is closed (bound on data lost to SIGKILL)
_INFINITE_SEC = 9223372036
_INFINITE_NSEC = 854775807


class BagError(RuntimeError):
    """A bag cannot be created, written or read; the message says why and where."""


# ---------------------------------------------------------------------------------------- QoS


@dataclass(frozen=True)
class QosSpec:
    """QoS profile as stored in rosbag2 v9 metadata (names in lower case, durations as sec/nsec)."""

    history: str = 'keep_last'
    depth: int = 10
    reliability: str = 'reliable'
    durability: str = 'volatile'
    deadline_ns: int | None = None  #: None = infinite
    lifespan_ns: int | None = None
    liveliness: str = 'automatic'
    liveliness_lease_duration_ns: int | None = None
    avoid_ros_namespace_conventions: bool = False

    @staticmethod
    def _dur(ns: int | None) -> dict[str, int]:
        if ns is None or ns >= 2**63 - 1:
            return {'sec': _INFINITE_SEC, 'nsec': _INFINITE_NSEC}
        return {'sec': ns // 1_000_000_000, 'nsec': ns % 1_000_000_000}

    def to_dict(self) -> dict[str, Any]:
        """The v9 metadata dict of this profile."""
        return {
            'history': self.history,
            'depth': int(self.depth),
            'reliability': self.reliability,
            'durability': self.durability,
            'deadline': self._dur(self.deadline_ns),
            'lifespan': self._dur(self.lifespan_ns),
            'liveliness': self.liveliness,
            'liveliness_lease_duration': self._dur(self.liveliness_lease_duration_ns),
            'avoid_ros_namespace_conventions': bool(self.avoid_ros_namespace_conventions),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> QosSpec:
        """Inverse of :meth:`to_dict` (also accepts rosbag2 v8 integer enums)."""
        enums = {
            'history': ['system_default', 'keep_last', 'keep_all', 'unknown'],
            'reliability': ['system_default', 'reliable', 'best_effort', 'unknown', 'best_available'],
            'durability': ['system_default', 'transient_local', 'volatile', 'unknown', 'best_available'],
            'liveliness': ['system_default', 'automatic', 'manual_by_node', 'manual_by_topic', 'unknown',
                           'best_available'],
        }

        def name(key: str) -> str:
            v = d.get(key, 'unknown')
            return enums[key][v] if isinstance(v, int) else str(v).lower()

        def dur(key: str) -> int | None:
            v = d.get(key) or {}
            sec, nsec = int(v.get('sec', 0)), int(v.get('nsec', 0))
            if sec == _INFINITE_SEC and nsec == _INFINITE_NSEC:
                return None
            return sec * 1_000_000_000 + nsec

        return cls(name('history'), int(d.get('depth', 0)), name('reliability'), name('durability'),
                   dur('deadline'), dur('lifespan'), name('liveliness'), dur('liveliness_lease_duration'),
                   bool(d.get('avoid_ros_namespace_conventions', False)))

    @classmethod
    def from_rclpy(cls, profile: Any) -> QosSpec:
        """From an ``rclpy.qos.QoSProfile`` (e.g. a publisher's offered QoS from the graph)."""

        def ns(d: Any) -> int | None:
            v = int(d.nanoseconds)
            return None if v == 0 or v >= 2**63 - 1 else v

        def pname(p: Any) -> str:
            return p.name.lower() if hasattr(p, 'name') else str(p).lower()

        return cls(pname(profile.history), int(profile.depth), pname(profile.reliability),
                   pname(profile.durability), ns(profile.deadline), ns(profile.lifespan),
                   pname(profile.liveliness), ns(profile.liveliness_lease_duration),
                   bool(profile.avoid_ros_namespace_conventions))

    def to_rclpy(self, default_depth: int = 1000) -> Any:
        """An ``rclpy.qos.QoSProfile`` for publishing with this profile (replay). Profiles learnt
        from the graph carry no history (``unknown``, depth 0): those get keep-last ``default_depth``."""
        from rclpy.duration import Duration
        from rclpy.qos import (
            DurabilityPolicy,
            HistoryPolicy,
            LivelinessPolicy,
            QoSProfile,
            ReliabilityPolicy,
        )

        def pol(enum: Any, v: str, default: str) -> Any:
            return enum[(v if v not in ('unknown', 'best_available') else default).upper()]

        kw: dict[str, Any] = {
            'history': pol(HistoryPolicy, self.history, 'keep_last'),
            'depth': int(self.depth) if self.depth > 0 and self.history != 'unknown' else default_depth,
            'reliability': pol(ReliabilityPolicy, self.reliability, 'reliable'),
            'durability': pol(DurabilityPolicy, self.durability, 'volatile'),
            'liveliness': pol(LivelinessPolicy, self.liveliness, 'automatic'),
        }
        for key in ('deadline', 'lifespan', 'liveliness_lease_duration'):
            v = getattr(self, key + '_ns')
            if v is not None:
                kw[key] = Duration(nanoseconds=v)
        return QoSProfile(**kw)


def qos_yaml(profiles: Iterable[QosSpec]) -> str:
    """The YAML text rosbag2 puts into an MCAP channel's ``offered_qos_profiles`` metadata."""
    dcts = [p.to_dict() for p in profiles]
    return yaml.safe_dump(dcts, default_flow_style=False, sort_keys=False).strip() if dcts else ''


# ------------------------------------------------------------------------ message definitions

_PRIMITIVE_SIZES = {
    'bool': 1, 'byte': 1, 'char': 1, 'int8': 1, 'uint8': 1, 'int16': 2, 'uint16': 2,
    'int32': 4, 'uint32': 4, 'float32': 4, 'int64': 8, 'uint64': 8, 'float64': 8,
}
_FIELD_TYPE_RE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')
DELIMITER = '=' * 80 + '\n'  #: line before each dependency of a ros2msg schema


def normalize_type(type_name: str) -> str:
    """``pkg/Type`` or ``pkg/msg/Type`` -> ``pkg/msg/Type``."""
    parts = type_name.strip().split('/')
    if len(parts) == 2:
        return f'{parts[0]}/msg/{parts[1]}'
    if len(parts) == 3:
        return type_name.strip()
    raise BagError(f'message type {type_name!r} is not of the form pkg/msg/Type')


def _share_file(type_name: str, ext: str) -> Path:
    from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

    pkg, ns, name = normalize_type(type_name).split('/')
    try:
        share = get_package_share_directory(pkg)
    except PackageNotFoundError as exc:
        raise BagError(f'package {pkg!r} of type {type_name!r} is not installed (AMENT_PREFIX_PATH)') from exc
    path = Path(share) / ns / f'{name}{ext}'
    if not path.is_file():
        raise BagError(f'no definition {path} for type {type_name!r}')
    return path


def msg_text(type_name: str) -> str:
    """The installed .msg text of one type (share/<pkg>/msg/<Type>.msg via ament_index)."""
    return _share_file(type_name, '.msg').read_text()


def _msg_dependencies(text: str, package: str) -> list[str]:
    """Field types of a .msg text that are messages, as rosbag2 finds them (sorted, unique)."""
    deps = set()
    for m in _FIELD_TYPE_RE.finditer(text):
        t = m.group(1)
        if t in _PRIMITIVE_SIZES or t in ('string', 'wstring'):
            continue
        deps.add(t if '/' in t else f'{package}/{t}')
    return sorted(deps)


def message_definition(type_name: str) -> str:
    """The complete ``ros2msg`` definition of a type, built the way rosbag2's
    LocalMessageDefinitionSource builds it: the root .msg text, then each dependency (depth first,
    sorted, each once) after a line of 80 ``=`` and ``MSG: pkg/Type``."""
    seen: set[str] = set()

    def rec(t: str) -> str:
        text = msg_text(t)
        out = text
        for dep in _msg_dependencies(text, normalize_type(t).split('/')[0]):
            key = normalize_type(dep)
            if key in seen:
                continue
            seen.add(key)
            out += '\n' + DELIMITER + f'MSG: {dep}\n' + rec(dep)
        return out

    return rec(type_name)


def type_hash(type_name: str) -> str:
    """The RIHS01 type description hash rosidl installed for a type ('' if unknown)."""
    try:
        data = json.loads(_share_file(type_name, '.json').read_text())
    except (BagError, ValueError):
        return ''
    want = normalize_type(type_name)
    for h in data.get('type_hashes', []):
        if h.get('type_name') == want:
            return h.get('hash_string', '')
    return ''


def message_class(type_name: str) -> type:
    """The generated Python class of a type (needs the type's Python package, e.g. via rclpy)."""
    pkg, ns, name = normalize_type(type_name).split('/')
    try:
        return getattr(importlib.import_module(f'{pkg}.{ns}'), name)
    except (ImportError, AttributeError) as exc:
        raise BagError(f'cannot import message type {type_name!r}: {exc}') from exc


def type_name_of(msg_or_class: Any) -> str:
    """``pkg/msg/Type`` of a generated message instance or class."""
    cls = msg_or_class if isinstance(msg_or_class, type) else type(msg_or_class)
    parts = cls.__module__.split('.')
    return f'{parts[0]}/{parts[1]}/{cls.__name__}'


# ------------------------------------------------------------------------- exact CDR length

_PRIM, _STR, _PRIM_SEQ, _PRIM_ARR, _STR_SEQ, _STR_ARR, _SUB, _SUB_SEQ, _SUB_ARR = range(9)
_FIELD_RE = re.compile(r'^\s*([a-zA-Z0-9_/]+)(<=\d+)?(\[(<=)?(\d*)\])?\s+([a-zA-Z0-9_]+)')


class CdrSizer:
    """Finds the exact end of a CDR (XCDR1) message from its .msg definitions.

    ``rclpy.serialization.serialize_message`` sizes Fast DDS's buffer by an estimate, so its bytes
    may carry trailing junk that strict readers reject. :meth:`trim` cuts a message to its exact
    length by walking the fields (strings and sequences read their lengths from the data).
    """

    def __init__(self) -> None:
        self._plans: dict[str, list[tuple]] = {}

    def plan(self, type_name: str) -> list[tuple]:
        """The field walk for a type (built from the installed .msg files, cached)."""
        key = normalize_type(type_name)
        if key in self._plans:
            return self._plans[key]
        pkg = key.split('/')[0]
        ops: list[tuple] = []
        self._plans[key] = ops  # recursion guard
        for line in msg_text(key).splitlines():
            op = self._field_op(line.split('#', 1)[0].strip(), key, pkg)
            if op is not None:
                ops.append(op)
        if not ops:
            ops.append((_PRIM, 1, 0))  # rosidl adds a uint8 to empty structures
        return ops

    def _field_op(self, line: str, key: str, pkg: str) -> tuple | None:
        """The walk step ``(kind, size or sub-plan, fixed count)`` of one .msg line of ``key`` (None: a
        blank line or a constant, which are not serialised)."""
        if not line:
            return None
        m = _FIELD_RE.match(line)
        if not m:
            raise BagError(f'cannot parse field {line!r} of {key}')
        base, _bound, arr, le, n, _name = m.groups()
        if line[m.end():].strip().startswith('='):
            return None  # constant: not serialised
        if base == 'wstring':
            raise BagError(f'wstring fields are not supported ({key})')
        # shape: 0 a single value, 1 a fixed-size array T[n], 2 a sequence T[] / bounded T[<=n]
        shape = 0 if arr is None else (1 if n != '' and not le else 2)
        count = int(n) if shape == 1 else 0
        if base in _PRIMITIVE_SIZES:
            return (_PRIM, _PRIM_ARR, _PRIM_SEQ)[shape], _PRIMITIVE_SIZES[base], count
        if base == 'string':
            return (_STR, _STR_ARR, _STR_SEQ)[shape], 0, count
        sub = self.plan(base if '/' in base else f'{pkg}/{base}')
        return (_SUB, _SUB_ARR, _SUB_SEQ)[shape], sub, count

    @staticmethod
    def _walk(ops: list[tuple], buf: bytes, pos: int, fmt_u32: str) -> int:
        """End position (after the 4-byte header) of the fields ``ops`` starting at ``pos``."""
        for kind, a, b in ops:
            if kind == _PRIM:
                pos = -(-pos // a) * a + a
            elif kind == _STR:
                pos = -(-pos // 4) * 4
                pos += 4 + struct.unpack_from(fmt_u32, buf, 4 + pos)[0]
            elif kind == _PRIM_ARR:
                pos = -(-pos // a) * a + a * b
            elif kind == _SUB:
                pos = CdrSizer._walk(a, buf, pos, fmt_u32)
            else:
                pos = CdrSizer._walk_repeated(kind, a, b, buf, pos, fmt_u32)
        return pos

    @staticmethod
    def _walk_repeated(kind: int, a: Any, b: int, buf: bytes, pos: int, fmt_u32: str) -> int:
        """``_walk`` of a sequence (its uint32 count read from the data) or of a fixed array of strings
        or structures (``b`` elements)."""
        if kind in (_PRIM_SEQ, _STR_SEQ, _SUB_SEQ):
            pos = -(-pos // 4) * 4
            b = struct.unpack_from(fmt_u32, buf, 4 + pos)[0]
            pos += 4
        if kind == _PRIM_SEQ:
            return -(-pos // a) * a + a * b if b else pos
        if kind in (_STR_SEQ, _STR_ARR):
            for _ in range(b):
                pos = -(-pos // 4) * 4
                pos += 4 + struct.unpack_from(fmt_u32, buf, 4 + pos)[0]
            return pos
        for _ in range(b):
            pos = CdrSizer._walk(a, buf, pos, fmt_u32)
        return pos

    def length(self, type_name: str, data: bytes) -> int:
        """Exact length in bytes (4-byte encapsulation header included) of a CDR message."""
        if len(data) < 4 or data[0] != 0 or data[1] not in (0, 1):
            raise BagError(f'{type_name}: not plain CDR data (encapsulation {bytes(data[:2]).hex()})')
        fmt = '<I' if data[1] == 1 else '>I'
        try:
            end = 4 + self._walk(self.plan(type_name), data, 0, fmt)
        except struct.error as exc:
            raise BagError(f'{type_name}: CDR data shorter than its fields ({len(data)} bytes)') from exc
        if end > len(data):
            raise BagError(f'{type_name}: CDR data shorter than its fields ({len(data)} < {end} bytes)')
        return end

    def trim(self, type_name: str, data: bytes) -> bytes:
        """``data`` cut to its exact CDR length."""
        end = self.length(type_name, data)
        return data if end == len(data) else bytes(data[:end])


# ------------------------------------------------------------------------------------ writer


@dataclass
class TopicInfo:
    """One topic of a bag."""

    name: str
    type: str
    qos: list[QosSpec] = field(default_factory=list)
    count: int = 0
    channel_id: int = 0
    type_hash: str = ''


TopicSpec = tuple[str, Any]  # (type name, QosSpec | rclpy QoSProfile | list of them | None)


def _as_qos_list(q: Any) -> list[QosSpec]:
    if q is None:
        return [QosSpec()]
    if isinstance(q, QosSpec):
        return [q]
    if isinstance(q, (list, tuple)):
        return [x if isinstance(x, QosSpec) else QosSpec.from_rclpy(x) for x in q]
    return [QosSpec.from_rclpy(q)]


def _os_error(exc: OSError, what: str, path: Path) -> BagError:
    if exc.errno == errno.ENOSPC:
        return BagError(f'no space left on device while {what} {path}: the bag is readable up to its '
                        f'last complete chunk (tools/ehss record --recover {path.parent})')
    if exc.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
        return BagError(f'cannot write {path}: {exc.strerror} (choose a writable folder)')
    return BagError(f'{what} {path} failed: {exc}')


_COMPRESSION_TYPES = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4, 'none': CompressionType.NONE}


def _check_writer_settings(compression: str, chunk_size: int, chunk_interval: float) -> None:
    """BagError with the reason for a compression, chunk size or chunk interval a writer cannot use."""
    if compression not in _COMPRESSION_TYPES:
        raise BagError(f'compression must be zstd, lz4 or none, not {compression!r}')
    if chunk_size < 1024:
        raise BagError(f'chunk_size {chunk_size} is below 1024 bytes')
    if not chunk_interval > 0:
        raise BagError(f'chunk_interval must be > 0 s, not {chunk_interval}')


class BagWriter:
    """Writes one rosbag2 folder (metadata.yaml + one MCAP file).

    ``topics`` maps a topic name to ``(type name, qos)``; more can be added with :meth:`add_topic`.
    :meth:`write` takes a message object (serialised with rclpy) or CDR bytes (trimmed to their
    exact length), a log time in ns and optionally a publish time. Use as a context manager or call
    :meth:`close`, which writes the summary and the final metadata.yaml.
    """

    def __init__(self, path: str | os.PathLike, topics: Mapping[str, TopicSpec] | None = None, *,
                 compression: str = 'zstd', chunk_size: int = CHUNK_SIZE,
                 chunk_interval: float = CHUNK_INTERVAL, overwrite: bool = False,
                 custom_data: Mapping[str, str] | None = None, fsync: bool = False) -> None:
        _check_writer_settings(compression, chunk_size, chunk_interval)
        self.path = Path(path)
        self.mcap_path = self.path / f'{self.path.name}_0.mcap'
        self.metadata_path = self.path / 'metadata.yaml'
        self.custom_data = dict(custom_data or {})
        self.chunk_interval = float(chunk_interval)
        self.fsync = fsync
        self.topics: dict[str, TopicInfo] = {}
        self.message_count = 0
        self.start_ns: int | None = None
        self.end_ns: int | None = None
        self.chunks_flushed = 0
        self._schemas: dict[str, int] = {}
        self._sizer = CdrSizer()
        self._chunk_open_since: float | None = None
        self._closed = False
        try:
            self._prepare_folder(overwrite)
            self._file = open(self.mcap_path, 'wb')  # noqa: SIM115 - closed in close()
            st = os.fstat(self._file.fileno())
            self._identity = (st.st_dev, st.st_ino)
        except OSError as exc:
            raise _os_error(exc, 'creating', self.mcap_path) from exc
        self.compression = compression
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=_COMPRESSION_TYPES[compression])
        try:
            self._writer.start(profile='ros2', library='ehss_record/0.1.0 (mcap-python)')
            for name, (type_name, qos) in (topics or {}).items():
                self.add_topic(name, type_name, qos, _write_metadata=False)
            self._file.flush()
            self.write_metadata()
        except OSError as exc:
            raise _os_error(exc, 'writing', self.mcap_path) from exc

    def taken_over(self) -> str:
        """Why the file this writer writes is no longer the bag at ``mcap_path`` ('' while it is): removed
        or replaced by another process (e.g. a second writer with ``overwrite``), so what is written is
        lost."""
        try:
            st = os.stat(self.mcap_path)
        except OSError:
            return f'{self.mcap_path} was removed while this writer wrote it'
        if (st.st_dev, st.st_ino) != self._identity:
            return (f'{self.mcap_path} was replaced by another file while this writer wrote it (another '
                    'recorder on the same output?): what this one wrote is lost')
        return ''

    def _prepare_folder(self, overwrite: bool) -> None:
        """Create the bag folder; an existing non-empty one only with ``overwrite`` (our two files go)."""
        if self.path.exists():
            if not self.path.is_dir():
                raise BagError(f'{self.path} exists and is not a folder')
            if any(self.path.iterdir()):
                if not overwrite:
                    raise BagError(f'bag folder {self.path} exists and is not empty (pass overwrite)')
                for p in (self.mcap_path, self.metadata_path):
                    if p.exists() and not p.is_symlink():
                        p.unlink()
        self.path.mkdir(parents=True, exist_ok=True)

    # -- topics
    def add_topic(self, name: str, type_name: str | type, qos: Any = None, *,
                  _write_metadata: bool = True) -> TopicInfo:
        """Register a topic (a schema for its type, one channel); idempotent for the same type."""
        tname = normalize_type(type_name if isinstance(type_name, str) else type_name_of(type_name))
        if name in self.topics:
            if self.topics[name].type != tname:
                raise BagError(f'topic {name} already recorded as {self.topics[name].type}, not {tname}')
            return self.topics[name]
        if tname not in self._schemas:
            self._schemas[tname] = self._writer.register_schema(
                name=tname, encoding='ros2msg', data=message_definition(tname).encode())
        qos_list = _as_qos_list(qos)
        thash = type_hash(tname)
        cid = self._writer.register_channel(
            topic=name, message_encoding='cdr', schema_id=self._schemas[tname],
            metadata={'offered_qos_profiles': qos_yaml(qos_list), 'topic_type_hash': thash})
        info = TopicInfo(name, tname, qos_list, 0, cid, thash)
        self.topics[name] = info
        self._sizer.plan(tname)
        if _write_metadata:
            self.write_metadata()
        return info

    # -- writing
    def write(self, topic: str, msg: Any, t_ns: int, publish_time_ns: int | None = None) -> None:
        """Append one message (object or CDR bytes) on ``topic`` with log time ``t_ns``."""
        info = self.topics.get(topic)
        if info is None:
            if isinstance(msg, (bytes, bytearray, memoryview)):
                raise BagError(f'topic {topic} is not registered (add_topic first when writing bytes)')
            info = self.add_topic(topic, type_name_of(msg))
        if isinstance(msg, (bytes, bytearray, memoryview)):
            data = bytes(msg)
        else:
            from rclpy.serialization import serialize_message

            data = serialize_message(msg)
        data = self._sizer.trim(info.type, data)
        t_ns = int(t_ns)
        pub_ns = int(publish_time_ns) if publish_time_ns is not None else t_ns
        try:
            self._writer.add_message(channel_id=info.channel_id, log_time=t_ns, data=data,
                                     publish_time=pub_ns, sequence=info.count)
        except OSError as exc:
            raise _os_error(exc, 'writing', self.mcap_path) from exc
        info.count += 1
        self.message_count += 1
        if self.start_ns is None or t_ns < self.start_ns:
            self.start_ns = t_ns
        if self.end_ns is None or t_ns > self.end_ns:
            self.end_ns = t_ns
        now = time.monotonic()
        if self._chunk_open_since is None:
            self._chunk_open_since = now
        elif now - self._chunk_open_since >= self.chunk_interval:
            self.flush()

    def maybe_flush(self) -> None:
        """Close the open chunk if it is older than ``chunk_interval`` (call from an idle timer)."""
        if self._chunk_open_since is not None and \
                time.monotonic() - self._chunk_open_since >= self.chunk_interval:
            self.flush()

    def flush(self) -> None:
        """Close the open chunk and hand everything to the OS (fsync if asked)."""
        if self._closed:
            return
        try:
            self._writer.flush()
            if self.fsync:
                os.fsync(self._file.fileno())
        except OSError as exc:
            raise _os_error(exc, 'writing', self.mcap_path) from exc
        self._chunk_open_since = None
        self.chunks_flushed += 1

    # -- metadata
    def metadata(self) -> dict[str, Any]:
        """The rosbag2 metadata dict (``rosbag2_bagfile_information``) of what is written so far."""
        start = self.start_ns or 0
        duration = (self.end_ns - self.start_ns) if self.start_ns is not None else 0
        return {
            'version': METADATA_VERSION,
            'storage_identifier': 'mcap',
            'duration': {'nanoseconds': duration},
            'starting_time': {'nanoseconds_since_epoch': start},
            'message_count': self.message_count,
            'topics_with_message_count': [
                {'topic_metadata': {'name': t.name, 'type': t.type, 'serialization_format': 'cdr',
                                    'offered_qos_profiles': [q.to_dict() for q in t.qos],
                                    'type_description_hash': t.type_hash},
                 'message_count': t.count}
                for t in sorted(self.topics.values(), key=lambda t: t.channel_id)],
            'compression_format': '',
            'compression_mode': '',
            'relative_file_paths': [self.mcap_path.name],
            'files': [{'path': self.mcap_path.name, 'starting_time': {'nanoseconds_since_epoch': start},
                       'duration': {'nanoseconds': duration}, 'message_count': self.message_count}],
            'custom_data': dict(self.custom_data) or None,
            'ros_distro': ROS_DISTRO,
        }

    def write_metadata(self) -> None:
        """(Re)write metadata.yaml atomically from what is written so far (and custom_data)."""
        text = yaml.safe_dump({'rosbag2_bagfile_information': self.metadata()}, sort_keys=False)
        tmp = self.metadata_path.with_suffix('.yaml.tmp')
        try:
            tmp.write_text(text)
            os.replace(tmp, self.metadata_path)
        except OSError as exc:
            raise _os_error(exc, 'writing', self.metadata_path) from exc

    def close(self) -> dict[str, Any]:
        """Finish the MCAP file (summary, indexes) and write the final metadata.yaml; return it."""
        if self._closed:
            return self.metadata()
        self._closed = True
        try:
            self._writer.add_metadata('rosbag2', {'serialized_metadata': yaml.safe_dump(
                self.metadata(), sort_keys=False)})
            self._writer.finish()
            self._file.flush()
            if self.fsync:
                os.fsync(self._file.fileno())
            self._file.close()
        except OSError as exc:
            try:
                self._file.close()
            except OSError:
                pass
            raise _os_error(exc, 'finishing', self.mcap_path) from exc
        self.write_metadata()
        return self.metadata()

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


# ------------------------------------------------------------------------------------ readers


@dataclass
class RawMessage:
    """One message as stored: topic, type, log/publish time [ns], CDR bytes."""

    topic: str
    type: str
    log_time: int
    publish_time: int
    data: bytes


def read_metadata(path: str | os.PathLike) -> dict[str, Any]:
    """``rosbag2_bagfile_information`` of a bag folder (its metadata.yaml)."""
    p = Path(path) / 'metadata.yaml'
    try:
        meta = yaml.safe_load(p.read_text())['rosbag2_bagfile_information']
    except (OSError, KeyError, TypeError, yaml.YAMLError, UnicodeDecodeError) as exc:
        raise BagError(f'{p} is not a rosbag2 metadata file: {exc}') from exc
    if not isinstance(meta, dict):
        raise BagError(f'{p} is not a rosbag2 metadata file: no rosbag2_bagfile_information mapping')
    return meta


def mcap_files(path: str | os.PathLike) -> list[Path]:
    """The MCAP files of a bag folder (from metadata.yaml, else every *.mcap), or a lone .mcap file."""
    p = Path(path)
    if p.is_file():
        return [p]
    if not p.is_dir():
        raise BagError(f'no bag at {p}')
    if (p / 'metadata.yaml').exists():
        try:
            listed = read_metadata(p).get('relative_file_paths') or []
        except BagError:
            listed = []  # a damaged metadata.yaml: the folder's .mcap files (BagReader reports it)
        files = [p / str(f) for f in listed if isinstance(f, str)]
        files = [f if f.exists() else p / Path(f).name for f in files]
        if files and all(f.exists() for f in files):
            return files
    files = sorted(p.glob('*.mcap'))
    if not files:
        raise BagError(f'{p} holds no .mcap file')
    return files


MCAP_MAGIC = MAGIC  #: the first 8 bytes of every MCAP file


@dataclass
class BagReport:
    """What reading a bag skipped: the scan of each MCAP file and the metadata.yaml cross-check."""

    path: str
    files: list[ScanReport] = field(default_factory=list)
    metadata_error: str | None = None     #: metadata.yaml unreadable (the MCAP's own copy is used)
    metadata_messages: int | None = None  #: message count metadata.yaml lists

    @property
    def messages(self) -> int:
        return sum(f.messages for f in self.files)

    @property
    def missing_from_metadata(self) -> int:
        """Messages metadata.yaml lists that the files do not hold. (A killed writer's metadata.yaml was
        written before its last messages, so it lists fewer, never more: no false alarm.)"""
        if self.metadata_messages is None:
            return 0
        return max(self.metadata_messages - self.messages, 0)

    @property
    def damaged(self) -> bool:
        """Something was skipped: a damaged or cut file, orphaned messages, or fewer messages than listed."""
        return any(f.damaged for f in self.files) or self.missing_from_metadata > 0

    @property
    def truncated(self) -> bool:
        return any(f.truncated for f in self.files)

    @property
    def corrupt(self) -> bool:
        return any(f.corrupt for f in self.files)

    @property
    def unfinished(self) -> bool:
        return any(f.unfinished for f in self.files)

    @property
    def lost_messages(self) -> int | None:
        """Messages known lost (None: some loss cannot be counted)."""
        per_file = [f.lost_messages for f in self.files]
        if None in per_file:
            return self.missing_from_metadata or None
        return max(sum(per_file), self.missing_from_metadata)  # type: ignore[arg-type]

    def warning(self) -> str:
        """'' for an intact bag, else what was skipped: a headline with the totals, then each damaged
        region (for stderr)."""
        if not self.damaged:
            return ''
        kinds = ' and '.join(k for k, on in (('corrupt', self.corrupt), ('truncated', self.truncated)) if on)
        lost = self.lost_messages
        skipped = sum(f.skipped_bytes for f in self.files)
        lines = [f'{self.path}: {kinds or "incomplete"}: {"an unknown number of" if lost is None else lost} '
                 f'messages lost, {self.messages} read, {skipped} bytes skipped']
        for f in self.files:
            lines += [f'  {d.text()}' for d in f.damages]
            if f.unknown_channel_messages:
                lines.append(f'  {f.unknown_channel_messages} skipped: their channel record was lost')
        if self.missing_from_metadata and not any(f.damages for f in self.files):
            lines.append(f'  metadata.yaml lists {self.metadata_messages} messages, the MCAP file holds '
                         f'{self.messages} (file cut at a record boundary?)')
        return '\n'.join(lines)

    def notes(self) -> list[str]:
        """Problems that lost no message (damaged summary, metadata.yaml, unfinished file, profile)."""
        out = [n for f in self.files for n in f.notes]
        if self.metadata_error:
            out.append(self.metadata_error)
        if self.unfinished:
            out.append('the MCAP file was not finalised (writer killed?): tools/ehss record --recover BAG '
                       'finalises it')
        return out

    def to_dict(self) -> dict[str, Any]:
        return {'damaged': self.damaged, 'corrupt': self.corrupt, 'truncated': self.truncated,
                'unfinished': self.unfinished, 'messages': self.messages, 'lost_messages': self.lost_messages,
                'skipped_bytes': sum(f.skipped_bytes for f in self.files),
                'regions': [asdict(d) for f in self.files for d in f.damages], 'notes': self.notes()}


class BagReader:
    """Reads a bag (folder or .mcap file) record by record, without rclpy, checking as it goes.

    Every record's framing and every chunk's CRC are checked (:mod:`ehss_record.scan`): a damaged
    chunk is skipped and reading goes on with the next intact one; a cut file ends after its last
    complete chunk. :attr:`report` (a :class:`BagReport`, filled by each pass over the messages) says
    what was skipped. :meth:`decoded` decodes with mcap_ros2 from the schemas stored in the bag.
    """

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        self.files = mcap_files(self.path)
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self._meta, meta_error = None, None
        if self.path.is_dir() and (self.path / 'metadata.yaml').exists():
            try:
                self._meta = read_metadata(self.path)
            except BagError as exc:
                meta_error = f'{exc} (ignored: the MCAP file is read on its own)'
        elif self.path.is_dir():
            meta_error = f'{self.path} has no metadata.yaml (the MCAP file is read on its own)'
        self.report = BagReport(str(self.path), metadata_error=meta_error)
        if self._meta is not None:
            count = self._meta.get('message_count')
            self.report.metadata_messages = count if isinstance(count, int) else None

    @property
    def truncated(self) -> bool:
        """The last pass found a cut or unfinished file (a killed writer)."""
        return self.report.truncated or self.report.unfinished

    def _fallback_channel(self, cid: int) -> tuple[Channel, Schema] | None:
        """A channel whose record was lost, rebuilt from metadata.yaml: BagWriter lists its topics in
        channel-id order (1, 2, ...) with their types and QoS."""
        topics = (self._meta or {}).get('topics_with_message_count') or []
        if not 1 <= cid <= len(topics):
            return None
        try:
            tm = topics[cid - 1]['topic_metadata']
            tname = normalize_type(tm['type'])
            qos = [QosSpec.from_dict(q) for q in tm.get('offered_qos_profiles') or []]
            definition = message_definition(tname)
        except (BagError, KeyError, TypeError, ValueError):
            return None
        sid = 10_000 + cid  # outside the writer's ids (1, 2, ...)
        sch = Schema(id=sid, name=tname, encoding='ros2msg', data=definition.encode())
        ch = Channel(id=cid, schema_id=sid, topic=tm['name'], message_encoding='cdr',
                     metadata={'offered_qos_profiles': qos_yaml(qos), 'topic_type_hash': tm.get(
                         'type_description_hash', '')})
        return ch, sch

    def _records(self) -> Iterator[tuple[tuple, McapScan]]:
        self.report.files = []
        for f in self.files:
            sc = McapScan(f, fallback=self._fallback_channel if self._meta else None)
            try:
                for rec in sc.records():
                    if not self.report.files or self.report.files[-1] is not sc.report:
                        self.report.files.append(sc.report)
                    yield rec, sc
            except ValueError as exc:
                raise BagError(f'{f}: {exc}') from exc
            if not self.report.files or self.report.files[-1] is not sc.report:
                self.report.files.append(sc.report)

    def _check_channel(self, ch: Channel, sch: Schema | None) -> None:
        if ch.message_encoding != 'cdr' or (sch is not None and sch.encoding != 'ros2msg'):
            raise BagError(f'{self.path}: {ch.topic} is not a ROS 2 channel (message encoding '
                           f'{ch.message_encoding!r}, schema encoding {sch.encoding if sch else None!r}; '
                           'expected cdr / ros2msg)')

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[RawMessage]:
        """Messages in file order (= log-time order for bags written by BagWriter)."""
        want = set(topics) if topics is not None else None
        checked: set[int] = set()
        for rec, sc in self._records():
            if rec[0] != 'message':
                continue
            ch = sc.channels[rec[1]]
            sch = sc.schemas.get(ch.schema_id)
            if ch.id not in checked:
                self._check_channel(ch, sch)
                checked.add(ch.id)
                self.channels[ch.id] = ch
                if sch is not None:
                    self.schemas[sch.id] = sch
            if want is None or ch.topic in want:
                yield RawMessage(ch.topic, sch.name if sch else '', rec[2], rec[3], rec[4])
        for sc_ch in list(self.channels.values()):
            self.channels.setdefault(sc_ch.id, sc_ch)

    def decoded(self, topics: Iterable[str] | None = None) -> Iterator[tuple[RawMessage, Any]]:
        """(raw message, decoded message) pairs, decoded with mcap_ros2's public decoder factory from
        the bag's schemas."""
        from mcap_ros2.decoder import DecoderFactory

        factory = DecoderFactory()
        decoders: dict[str, Any] = {}
        for m in self.messages(topics):
            dec = decoders.get(m.type)
            if dec is None:
                sch = next(s for s in self.schemas.values() if s.name == m.type)
                dec = decoders[m.type] = factory.decoder_for('cdr', sch)
                if dec is None:
                    raise BagError(f'{self.path}: cannot decode {m.topic} ({m.type}): not a ros2msg schema')
            yield m, dec(m.data)

    def topics(self) -> dict[str, TopicInfo]:
        """Topics with their message counts, by scanning the file (works on damaged and cut bags)."""
        out: dict[str, TopicInfo] = {}
        for m in self.messages():
            t = out.get(m.topic)
            if t is None:
                t = out[m.topic] = TopicInfo(m.topic, m.type)
            t.count += 1
        for ch in self._all_channels():
            if ch.topic not in out:
                sch = self.schemas.get(ch.schema_id)
                out[ch.topic] = TopicInfo(ch.topic, sch.name if sch else '')
            info = out[ch.topic]
            info.channel_id = ch.id
            try:
                info.qos = [QosSpec.from_dict(d) for d in
                            (yaml.safe_load(ch.metadata.get('offered_qos_profiles', '')) or [])]
            except (yaml.YAMLError, AttributeError, TypeError):
                pass
            info.type_hash = ch.metadata.get('topic_type_hash', '')
        return out

    def _all_channels(self) -> list[Channel]:
        """Channels of the last pass, also those without messages (data records and summary)."""
        return sorted(self.channels.values(), key=lambda c: c.id)


def check_bag(path: str | os.PathLike) -> BagReport:
    """Read a whole bag once and return what was skipped (no decoding)."""
    reader = BagReader(path)
    for _ in reader.messages():
        pass
    return reader.report


def read_series(path: str | os.PathLike, topic: str, fields: Iterable[str]) -> dict[str, Any]:
    """Arrays of the named fields (dotted paths, e.g. ``header.stamp.sec``) of one topic, plus
    ``log_time`` [ns]. Decoded with mcap_ros2 (no rclpy)."""
    import numpy as np

    fields = list(fields)
    cols: dict[str, list] = {f: [] for f in fields}
    cols['log_time'] = []
    for raw, msg in BagReader(path).decoded([topic]):
        cols['log_time'].append(raw.log_time)
        for f in fields:
            v = msg
            for part in f.split('.'):
                v = getattr(v, part)
            cols[f].append(v)
    return {k: np.asarray(v) for k, v in cols.items()}


def bag_custom_data(path: str | os.PathLike, reader: BagReader | None = None) -> dict[str, str]:
    """custom_data of a bag: metadata.yaml's, else (damaged or missing) the copy in the MCAP file's
    ``rosbag2`` metadata record that BagWriter stores when it finishes ({} if neither is readable)."""
    try:
        custom = read_metadata(path).get('custom_data') or {}
        if isinstance(custom, dict):
            return {str(k): str(v) for k, v in custom.items()}
    except BagError:
        pass
    reader = reader or BagReader(path)
    if not reader.report.files:
        for _ in reader.messages():
            pass
    for f in reader.report.files:
        text = f.metadata.get('rosbag2', {}).get('serialized_metadata')
        try:
            custom = (yaml.safe_load(text) or {}).get('custom_data') if text else None
        except yaml.YAMLError:
            custom = None
        if isinstance(custom, dict):
            return {str(k): str(v) for k, v in custom.items()}
    return {}


def recover(path: str | os.PathLike) -> tuple[dict[str, Any], BagReport]:
    """Rewrite a killed, cut or damaged bag into a finalised one (summary, indexes, exact counts in
    metadata.yaml) that every reader opens. Keeps every message of every intact chunk, also those after
    a damaged one; returns the new metadata and the report of what the old file lost."""
    path = Path(path)
    files = mcap_files(path)
    if len(files) != 1:
        raise BagError(f'recover handles one-file bags, {path} has {len(files)}')
    src = files[0]
    bag_dir = path if path.is_dir() else src.parent
    reader = BagReader(bag_dir if path.is_dir() else src)
    messages = list(reader.messages())
    report = reader.report
    topics = reader.topics()
    old_custom = bag_custom_data(bag_dir, reader) if path.is_dir() else {}
    broken = src.with_suffix('.mcap.broken')
    os.replace(src, broken)
    meta = bag_dir / 'metadata.yaml'
    if meta.exists():
        meta.unlink()
    with BagWriter(bag_dir, {}, overwrite=True, custom_data=old_custom) as w:
        for t in sorted(topics.values(), key=lambda t: t.channel_id):
            w.add_topic(t.name, t.type, t.qos or None)
        for m in messages:
            w.write(m.topic, m.data, m.log_time, m.publish_time)
    if w.mcap_path != src:  # keep the original file name
        os.replace(w.mcap_path, src)
        w.mcap_path = src
        w.write_metadata()
    broken.unlink()
    return read_metadata(bag_dir), report
