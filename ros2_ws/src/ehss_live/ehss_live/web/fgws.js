// A minimal Foxglove WebSocket protocol client (subprotocol foxglove.sdk.v1) for the dashboard:
// advertisements, subscriptions by topic (cdr messages decoded with EhssCdr, json parsed), and JSON
// service calls whose failures reject with the server's message. Exposes window.EhssFoxglove.
(function (global) {
  'use strict';
  const SUBPROTOCOL = 'foxglove.sdk.v1';

  class Client {
    constructor(url, { onState } = {}) {
      this.url = url;
      this.onState = onState || (() => {});
      this.channels = new Map();     // channel id -> channel (with .decode)
      this.services = new Map();     // name -> service
      this.wanted = new Map();       // topic -> handler(msg, logTimeNs)
      this.subs = new Map();         // subscription id -> channel id
      this.nextSub = 1;
      this.nextCall = 1;
      this.calls = new Map();        // call id -> {resolve, reject, timer}
      this.utf8 = new TextDecoder();
      this.connect();
    }

    connect() {
      this.channels.clear(); this.services.clear(); this.subs.clear();
      const ws = new WebSocket(this.url, [SUBPROTOCOL]);
      ws.binaryType = 'arraybuffer';
      ws.onopen = () => this.onState('connected');
      ws.onclose = () => {
        this.onState('disconnected');
        for (const c of this.calls.values()) { clearTimeout(c.timer); c.reject(new Error('connection closed')); }
        this.calls.clear();
        setTimeout(() => this.connect(), 2000);
      };
      ws.onmessage = (ev) => (typeof ev.data === 'string' ? this.onJson(JSON.parse(ev.data)) : this.onBinary(ev.data));
      this.ws = ws;
    }

    onJson(m) {
      if (m.op === 'advertise') {
        for (const ch of m.channels) {
          try {
            ch.decode = ch.encoding === 'cdr' ? global.EhssCdr.makeDecoder(ch.schemaName, ch.schema)
              : (bytes) => JSON.parse(this.utf8.decode(bytes));
          } catch (e) { console.warn('cannot decode', ch.topic, e); continue; }
          this.channels.set(ch.id, ch);
        }
        this.resubscribe();
      } else if (m.op === 'unadvertise') {
        for (const id of m.channelIds) this.channels.delete(id);
      } else if (m.op === 'advertiseServices') {
        for (const s of m.services) this.services.set(s.name, s);
      } else if (m.op === 'serviceCallFailure') {
        const c = this.calls.get(m.callId);
        if (c) { this.calls.delete(m.callId); clearTimeout(c.timer); c.reject(new Error(m.message)); }
      }
    }

    onBinary(buf) {
      const dv = new DataView(buf);
      const op = dv.getUint8(0);
      if (op === 1) {
        const ch = this.channels.get(this.subs.get(dv.getUint32(1, true)));
        if (!ch) return;
        const handler = this.wanted.get(ch.topic);
        if (handler) handler(ch.decode(new Uint8Array(buf, 13)), dv.getBigUint64(5, true));
      } else if (op === 3) {
        const call = dv.getUint32(5, true);
        const n = dv.getUint32(9, true);
        const c = this.calls.get(call);
        if (!c) return;
        this.calls.delete(call); clearTimeout(c.timer);
        const text = this.utf8.decode(new Uint8Array(buf, 13 + n));
        c.resolve(text ? JSON.parse(text) : {});
      }
    }

    subscribe(topic, handler) { this.wanted.set(topic, handler); this.resubscribe(); }

    resubscribe() {
      if (!this.ws || this.ws.readyState !== WebSocket.OPEN) return;
      const have = new Set(this.subs.values());
      const subscriptions = [];
      for (const [id, ch] of this.channels) {
        if (this.wanted.has(ch.topic) && !have.has(id)) {
          const sid = this.nextSub++;
          this.subs.set(sid, id);
          subscriptions.push({ id: sid, channelId: id });
        }
      }
      if (subscriptions.length) this.ws.send(JSON.stringify({ op: 'subscribe', subscriptions }));
    }

    call(name, request, timeoutMs = 10000) {
      const svc = this.services.get(name);
      if (!svc || this.ws.readyState !== WebSocket.OPEN) {
        return Promise.reject(new Error('service ' + name + ' is not available (bridge not connected)'));
      }
      const id = this.nextCall++;
      const enc = new TextEncoder();
      const encoding = enc.encode('json');
      const payload = enc.encode(JSON.stringify(request));
      const buf = new Uint8Array(13 + encoding.length + payload.length);
      const dv = new DataView(buf.buffer);
      dv.setUint8(0, 2); dv.setUint32(1, svc.id, true); dv.setUint32(5, id, true);
      dv.setUint32(9, encoding.length, true);
      buf.set(encoding, 13); buf.set(payload, 13 + encoding.length);
      return new Promise((resolve, reject) => {
        const timer = setTimeout(() => { this.calls.delete(id); reject(new Error('no answer from ' + name)); }, timeoutMs);
        this.calls.set(id, { resolve, reject, timer });
        this.ws.send(buf);
      });
    }
  }

  global.EhssFoxglove = { Client, SUBPROTOCOL };
})(window);
