// ros2msg schema parser and CDR (XCDR1) reader for the dashboard: decodes a channel's messages from
// the schema text the server advertised (the .msg text with its dependencies, sections separated by
// a line of 80 '=' and "MSG: pkg/Type"). No dependencies; exposes window.EhssCdr.
(function (global) {
  'use strict';
  const PRIM = {
    bool: 1, byte: 1, char: 1, int8: 1, uint8: 1, int16: 2, uint16: 2, int32: 4, uint32: 4,
    int64: 8, uint64: 8, float32: 4, float64: 8,
  };
  const FIELD = /^([a-zA-Z0-9_/]+)(<=\d+)?(\[(<=)?(\d*)\])?\s+([a-zA-Z0-9_]+)(.*)$/;

  function shortName(name) {            // pkg/msg/Type -> pkg/Type
    const p = name.trim().split('/');
    return p.length === 3 ? p[0] + '/' + p[2] : name.trim();
  }

  function parseFields(body, pkg) {
    const fields = [];
    for (const raw of body.split('\n')) {
      const line = raw.replace(/#.*$/, '').trim();
      if (!line || line.startsWith('MSG:')) continue;
      const m = FIELD.exec(line);
      if (!m) throw new Error('cannot parse field "' + line + '"');
      const [, base, , arr, le, n, name, rest] = m;
      if (rest.trim().startsWith('=')) continue;          // constant: not serialised
      let type = base;
      const complex = !(base in PRIM) && base !== 'string' && base !== 'wstring';
      if (complex) type = shortName(base.includes('/') ? base : pkg + '/' + base);
      fields.push({
        name, type, complex, array: arr !== undefined,
        fixed: arr !== undefined && n !== '' && !le ? parseInt(n, 10) : null,
      });
    }
    return fields;
  }

  function parseSchema(rootName, text) {
    const types = {};
    const sections = text.split(/^={80}[ \t]*$/m);
    sections.forEach((sec, i) => {
      let name = rootName;
      let body = sec;
      if (i > 0) {
        const m = /^\s*MSG:\s*(\S+)/m.exec(sec);
        if (!m) throw new Error('schema section ' + i + ' has no MSG: line');
        name = m[1];
        body = sec.slice(m.index + m[0].length);
      }
      const key = shortName(name);
      types[key] = parseFields(body, key.split('/')[0]);
    });
    return { root: shortName(rootName), types };
  }

  function makeDecoder(rootName, text) {
    const schema = parseSchema(rootName, text);
    const utf8 = new TextDecoder();
    return function decode(bytes) {
      const dv = new DataView(bytes.buffer, bytes.byteOffset, bytes.byteLength);
      const le = (bytes[1] & 1) === 1;   // encapsulation 0x0001 = CDR little endian
      let off = 4;
      const align = (n) => { const r = (off - 4) % n; if (r) off += n - r; };
      function prim(t) {
        const size = PRIM[t];
        align(size);
        let v;
        switch (t) {
          case 'bool': v = dv.getUint8(off) !== 0; break;
          case 'byte': case 'char': case 'uint8': v = dv.getUint8(off); break;
          case 'int8': v = dv.getInt8(off); break;
          case 'int16': v = dv.getInt16(off, le); break;
          case 'uint16': v = dv.getUint16(off, le); break;
          case 'int32': v = dv.getInt32(off, le); break;
          case 'uint32': v = dv.getUint32(off, le); break;
          case 'int64': v = Number(dv.getBigInt64(off, le)); break;
          case 'uint64': v = Number(dv.getBigUint64(off, le)); break;
          case 'float32': v = dv.getFloat32(off, le); break;
          default: v = dv.getFloat64(off, le);
        }
        off += size;
        return v;
      }
      function str() {
        align(4);
        const n = dv.getUint32(off, le);
        off += 4;
        const s = utf8.decode(bytes.subarray(off, off + Math.max(0, n - 1)));
        off += n;
        return s;
      }
      function one(f) {
        if (f.complex) return msg(f.type);
        if (f.type === 'string' || f.type === 'wstring') return str();
        return prim(f.type);
      }
      function field(f) {
        if (!f.array) return one(f);
        let n = f.fixed;
        if (n === null) { align(4); n = dv.getUint32(off, le); off += 4; }
        const out = new Array(n);
        for (let i = 0; i < n; i++) out[i] = one(f);
        return out;
      }
      function msg(type) {
        const fields = schema.types[type];
        if (!fields) throw new Error('type ' + type + ' is not in the schema');
        const o = {};
        for (const f of fields) o[f.name] = field(f);
        return o;
      }
      return msg(schema.root);
    };
  }

  global.EhssCdr = { parseSchema, makeDecoder };
})(typeof window !== 'undefined' ? window : globalThis);
