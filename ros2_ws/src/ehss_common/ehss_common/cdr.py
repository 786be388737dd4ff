"""Fixed-layout CDR for the per-tick messages: ``struct`` pack/unpack instead of rosidl message objects.

Publishing a rosidl Python message costs a Python -> C conversion of every field and a serialization
(~5 us for a ValveCommand, ~15-25 us for a PlantState here, more under load); setting its fields through
the generated setters costs again. A message whose strings and sequence lengths are fixed (the lab's
``plant_state``, ``valve_command``, ``joint_states``, ``/clock``, ``reference``; ``controller_state``
per law) has a fixed byte layout, so it can be packed with one ``struct.Struct.pack`` call and handed to
``Publisher.publish(bytes)`` (rclpy's ``publish_raw``), and a ``raw=True`` subscription's bytes can be
unpacked with one ``unpack_from``.

``Layout(msg_type, fixed)`` derives that layout from the message definition
(``get_fields_and_field_types``, recursively): encapsulation header ``00 01 00 00`` (CDR little endian,
what Fast DDS writes), every primitive aligned to its size (at most 8) relative to the start of the
payload, strings as ``uint32 length incl. NUL + bytes + NUL``, sequences as ``uint32 count +
elements``. ``fixed`` gives the value of every string and string sequence (``{'header.frame_id': ''}``)
and the length of every numeric sequence (``{'position': 1}``); everything else is a variable, in
definition order, named by its dotted path (``layout.fields``). Padding bytes are written as zeros (Fast
DDS leaves them uninitialised), so a packed message is what ``rclpy.serialization.serialize_message``
produces for the same values except in padding (``tests/test_cdr.py`` checks every lab message byte by
byte outside the padding and by round trip).

``layout.pack(*values)`` -> bytes; ``layout.unpack(data)`` -> tuple of the variables, or None when the
bytes do not have this layout (another frame_id, another sequence length, another encoding): then
``layout.unpack_any(data)`` deserializes with rclpy and reads the same fields.
"""
from __future__ import annotations

import struct
from collections.abc import Mapping, Sequence

_PRIM = {
    'boolean': '?', 'octet': 'B', 'byte': 'B', 'char': 'B', 'uint8': 'B', 'int8': 'b',
    'int16': 'h', 'uint16': 'H', 'int32': 'i', 'uint32': 'I', 'int64': 'q', 'uint64': 'Q',
    'float': 'f', 'float32': 'f', 'double': 'd', 'float64': 'd',
}
ENCAPSULATION = b'\x00\x01\x00\x00'   # CDR_LE, options 0


class LayoutError(ValueError):
    """The message type has a field this fixed layout cannot express (say which)."""


class _Builder:
    def __init__(self) -> None:
        self.fmt: list[str] = []
        self.args: list[tuple[bool, object]] = []   # (is_variable, name or constant)
        self.pad_bytes: list[int] = []               # absolute offsets of padding bytes
        self.offset = 4                               # after the encapsulation header

    def align(self, n: int) -> None:
        rel = self.offset - 4
        pad = (-rel) % n
        if pad:
            self.fmt.append(f'{pad}x')
            self.pad_bytes.extend(range(self.offset, self.offset + pad))
            self.offset += pad

    def prim(self, code: str, name: str | None = None, const: object = None) -> None:
        size = struct.calcsize(code)
        self.align(min(size, 8))
        self.fmt.append(code)
        self.args.append((name is not None, name if name is not None else const))
        self.offset += size

    def string(self, text: str) -> None:
        data = text.encode() + b'\x00'
        self.prim('I', const=len(data))
        self.fmt.append(f'{len(data)}s')
        self.args.append((False, data))
        self.offset += len(data)


def _fields(msg_type) -> list[tuple[str, str]]:
    return list(msg_type.get_fields_and_field_types().items())


def _nested_type(msg_type, field: str):
    return type(getattr(msg_type(), field))


def _walk(b: _Builder, msg_type, prefix: str, fixed: Mapping[str, object], names: list[str]) -> None:
    for field, typ in _fields(msg_type):
        path = prefix + field
        if typ in _PRIM:
            b.prim(_PRIM[typ], name=path)
            names.append(path)
        elif typ == 'string' or typ.startswith('string<'):
            b.string(str(_fixed(fixed, msg_type, path, 'a string needs a fixed value')))
        elif typ.startswith('sequence<'):
            spec = _fixed(fixed, msg_type, path, 'a sequence needs a fixed length or value')
            _sequence(b, msg_type, path, typ[len('sequence<'):-1].split(',')[0], spec, names)
        elif '/' in typ and '[' not in typ and '<' not in typ:
            _walk(b, _nested_type(msg_type, field), path + '.', fixed, names)
        else:
            raise LayoutError(f'{msg_type.__name__}.{path}: type {typ} is not supported')


def _fixed(fixed: Mapping[str, object], msg_type, path: str, why: str) -> object:
    if path not in fixed:
        raise LayoutError(f'{msg_type.__name__}.{path}: {why}')
    return fixed[path]


def _sequence(b: _Builder, msg_type, path: str, inner: str, spec: object, names: list[str]) -> None:
    if inner == 'string' or inner.startswith('string<'):
        items = list(spec)
        b.prim('I', const=len(items))
        for s in items:
            b.string(str(s))
    elif inner in _PRIM:
        n = int(spec)
        b.prim('I', const=n)
        for i in range(n):
            b.prim(_PRIM[inner], name=f'{path}[{i}]')
            names.append(f'{path}[{i}]')
    else:
        raise LayoutError(f'{msg_type.__name__}.{path}: sequences of {inner} are not supported')


class Layout:
    """The fixed CDR layout of ``msg_type`` with ``fixed`` strings and sequence lengths (module docstring)."""

    def __init__(self, msg_type, fixed: Mapping[str, object] | None = None) -> None:
        self.msg_type = msg_type
        self.fixed = dict(fixed or {})
        b = _Builder()
        names: list[str] = []
        _walk(b, msg_type, '', self.fixed, names)
        unused = set(self.fixed) - _fixable_paths(msg_type)
        if unused:
            raise LayoutError(f'{msg_type.__name__}: no string/sequence field(s) {sorted(unused)}')
        self.fields: tuple[str, ...] = tuple(names)
        self.pad_bytes: tuple[int, ...] = tuple(b.pad_bytes)
        self._struct = struct.Struct('<4s' + ''.join(b.fmt))
        self.size = self._struct.size
        consts = [(False, ENCAPSULATION)] + b.args
        self._const_template = [None if var else c for var, c in consts]
        self.pack = self._make_pack(consts)
        probe = self._struct.pack(*[c if c is not None else 0 for c in self._const_template])
        spans = _spans(self._struct.format, len(consts))
        mask = bytearray(len(probe))
        var_fmt = ['<']
        for (var, _), (start, end) in zip(consts, spans, strict=True):
            if not var:
                mask[start:end] = b'\xff' * (end - start)
        # the variables only: every constant and padding byte skipped ('x'), so unpack_from returns them
        pos = 0
        for (var, _), (start, end), code in zip(consts, spans, _codes(self._struct.format), strict=True):
            if start > pos:
                var_fmt.append(f'{start - pos}x')
            var_fmt.append(code if var else f'{end - start}x')
            pos = end
        self._var_struct = struct.Struct(''.join(var_fmt))
        self._const_spans = _runs(mask)
        self._const_bytes = [probe[a:z] for a, z in self._const_spans]
        self.matches = self._make_matches()

    def _make_pack(self, consts: list[tuple[bool, object]]):
        """A ``pack(*variables)`` function with the constants bound in (generated once, no per-call loop)."""
        env = {'_pack': self._struct.pack}
        params, call = [], []
        for i, (var, c) in enumerate(consts):
            if var:
                params.append(f'v{len(params)}')
                call.append(params[-1])
            else:
                env[f'c{i}'] = c
                call.append(f'c{i}')
        src = f'def pack({", ".join(params)}):\n    return _pack({", ".join(call)})\n'
        exec(compile(src, f'<cdr pack {self.msg_type.__name__}>', 'exec'), env)  # noqa: S102 - own source
        return env['pack']

    def _make_matches(self):
        """``matches(data)``: True when ``data`` has exactly this layout (trailing padding allowed)."""
        env = {f'c{i}': c for i, c in enumerate(self._const_bytes)}
        tests = [f'len(d) >= {self.size}']
        tests += [f'd[{a}:{z}] == c{i}' for i, (a, z) in enumerate(self._const_spans)]
        src = f'def matches(d):\n    return {" and ".join(tests)}\n'
        exec(compile(src, f'<cdr matches {self.msg_type.__name__}>', 'exec'), env)  # noqa: S102 - own source
        return env['matches']

    def unpack(self, data: bytes) -> tuple | None:
        """The variables of ``data`` in ``fields`` order, or None when it has another layout."""
        if not self.matches(data):
            return None
        return self._var_struct.unpack_from(data)

    def unpack_any(self, data: bytes) -> tuple:
        """``unpack``, or (for another layout) rclpy's deserializer and the same fields."""
        vals = self.unpack(data)
        if vals is not None:
            return vals
        from rclpy.serialization import deserialize_message
        return self.values_of(deserialize_message(data, self.msg_type))

    def values_of(self, msg) -> tuple:
        """The variables of a message object, in ``fields`` order."""
        out = []
        for path in self.fields:
            obj = msg
            for part in path.split('.'):
                if part.endswith(']'):
                    name, idx = part[:-1].split('[')
                    obj = getattr(obj, name)[int(idx)]
                else:
                    obj = getattr(obj, part)
            out.append(obj)
        return tuple(out)

    def pack_msg(self, msg) -> bytes:
        """Pack a message object (its fixed strings/lengths must match; used in tests and cold paths)."""
        return self.pack(*self.values_of(msg))


def _fixable_paths(msg_type, prefix: str = '') -> set[str]:
    out = set()
    for field, typ in _fields(msg_type):
        path = prefix + field
        if typ.startswith('string') or typ.startswith('sequence<'):
            out.add(path)
        elif '/' in typ and '[' not in typ and '<' not in typ:
            out |= _fixable_paths(_nested_type(msg_type, field), path + '.')
    return out


def _format_items(fmt: str):
    """(count, code) of each item of a struct format, byte-order prefix skipped ('4s' -> (4, 's'))."""
    i = 1 if fmt.startswith(('<', '>', '=', '!', '@')) else 0
    while i < len(fmt):
        j = i
        while fmt[j].isdigit():
            j += 1
        yield (int(fmt[i:j]) if j > i else 1), fmt[j]
        i = j + 1


def _spans(fmt: str, n_items: int) -> list[tuple[int, int]]:
    """Byte span of each packed item of a '<...' struct format (padding 'x' belongs to no item)."""
    spans = []
    off = 0
    for count, code in _format_items(fmt):
        if code == 'x':
            off += count
        elif code == 's':
            spans.append((off, off + count))
            off += count
        else:
            size = struct.calcsize('<' + code)
            for _ in range(count):
                spans.append((off, off + size))
                off += size
    if len(spans) != n_items:
        raise AssertionError(f'struct format {fmt!r}: {len(spans)} items, expected {n_items}')
    return spans


def _codes(fmt: str) -> list[str]:
    """The struct code of each packed item of a '<...' format, in order ('Ns' for strings)."""
    out = []
    for count, code in _format_items(fmt):
        if code == 's':
            out.append(f'{count}s')
        elif code != 'x':
            out.extend([code] * count)
    return out


def _runs(mask: Sequence[int]) -> list[tuple[int, int]]:
    runs, start = [], None
    for i, m in enumerate(mask):
        if m and start is None:
            start = i
        elif not m and start is not None:
            runs.append((start, i))
            start = None
    if start is not None:
        runs.append((start, len(mask)))
    return runs
