// The ehss-hil live dashboard: plots position vs reference, current with the limit and the tracking
// error on plant time (header stamps: the three topics of one step line up), shows the loop
// counters of the bridge's live/loop channel, and steers the rig through the bridge's services.
(function () {
  'use strict';
  const WINDOW_S = 20;        // plant seconds kept in the plots
  const LAWS = ['backstepping', 'backstepping_dt', 'smc', 'pid'];
  const $ = (id) => document.getElementById(id);
  // t0: stamp of the first sample (realtime stamps are wall clock, lockstep ones plant time)
  const state = { points: 0, loop: null, limit: null, charts: {}, dirty: false, cfg: null, t0: null };
  window.ehssLive = state;

  function stampS(header) { return header.stamp.sec + header.stamp.nanosec * 1e-9; }

  // A table of rows (x plus one column per series, null where a row has no value), kept sorted by x.
  class Series {
    constructor(names) { this.names = names; this.x = []; this.cols = names.map(() => []); }
    add(x, values) {
      const last = this.x.length ? this.x[this.x.length - 1] : -Infinity;
      if (x < last - 1.0) { this.clear(); state.t0 = x; }  // plant time went back: a reset
      if (state.t0 === null) state.t0 = x;              // the x axis counts from the first sample
      let i = this.x.length;
      while (i > 0 && this.x[i - 1] > x) i--;
      this.x.splice(i, 0, x);
      this.cols.forEach((c, k) => c.splice(i, 0, k in values ? values[k] : null));
      const cut = this.x[this.x.length - 1] - WINDOW_S;
      let n = 0;
      while (n < this.x.length && this.x[n] < cut) n++;
      if (n) { this.x.splice(0, n); this.cols.forEach((c) => c.splice(0, n)); }
      state.points += 1;
      state.dirty = true;
    }
    clear() { this.x = []; this.cols = this.names.map(() => []); }
    data() { return [this.x.map((v) => v - state.t0), ...this.cols]; }
  }

  const tables = {
    position: new Series(['position x3', 'reference r']),
    current: new Series(['applied current', 'command u']),
    error: new Series(['e1']),
  };
  const colors = ['#1565c0', '#ef6c00', '#2e7d32', '#6a1b9a'];

  function makeChart(key, extra = []) {
    const t = tables[key];
    const names = [...t.names, ...extra];
    const el = $('plot-' + key);
    const opts = {
      width: Math.max(300, el.clientWidth || 700), height: 190,
      scales: { x: { time: false } },
      axes: [{ label: 'time since the first sample [s] (header stamps)' }, { size: 64 }],
      series: [{ label: 't [s]' }, ...names.map((n, i) => ({
        label: n, stroke: i < t.names.length ? colors[i] : '#c62828', width: i < t.names.length ? 1.5 : 1,
        dash: i < t.names.length ? undefined : [6, 4], spanGaps: true, points: { show: false },
      }))],
    };
    state.charts[key] = new uPlot(opts, [[], ...names.map(() => [])], el);
  }

  function redraw() {
    if (state.dirty) {
      state.dirty = false;
      state.charts.position.setData(tables.position.data());
      state.charts.error.setData(tables.error.data());
      const c = tables.current.data();
      const lim = state.limit;
      c.push(c[0].map(() => (lim ? lim : null)), c[0].map(() => (lim ? -lim : null)));
      state.charts.current.setData(c);
      $('points').textContent = String(state.points);
    }
    requestAnimationFrame(redraw);
  }

  function fmt(v, digits = 0) { return v === undefined || v === null ? '–' : Number(v).toFixed(digits); }

  function showLoop(m) {
    state.loop = m;
    if (typeof m.current_limit === 'number') state.limit = m.current_limit;
    $('c-mode').textContent = m.mode || '–';
    $('c-controller').textContent = m.controller || '–';
    $('c-ticks').textContent = fmt(m.ticks);
    $('c-on_time').textContent = fmt(m.on_time_commands);
    $('c-late').textContent = fmt(m.late_commands);
    $('c-missing').textContent = fmt(m.missing_commands);
    const f = m.on_time_fraction;
    $('c-fraction').textContent = f === undefined ? '–' : (100 * f).toFixed(2) + ' %';
    $('c-fraction').className = f !== undefined && f < 0.99 ? 'warn' : '';
    $('c-watchdog').textContent = fmt(m.watchdog_trips);
    $('c-p99').textContent = m.period_err_p99_us === undefined ? '–' : fmt(m.period_err_p99_us) + ' µs';
    $('c-status').textContent = m.message || '–';
    if (document.activeElement !== $('limit') && state.limit !== null && $('limit').value === '') {
      $('limit').value = String(state.limit);
    }
    state.dirty = true;
  }

  function say(text, kind) {
    const el = $('message');
    el.textContent = text;
    el.className = 'message ' + kind;
  }

  async function request(what, service, body) {
    say(what + '…', 'pending');
    try {
      const res = await state.client.call(state.cfg.namespace.replace(/\/$/, '') + '/' + service, body);
      say(what + ': done ' + JSON.stringify(res), 'ok');
      return res;
    } catch (e) {
      say(what + ' refused: ' + e.message.replace(/^Refused: /, ''), 'refused');
      return null;
    }
  }

  function wireControls() {
    const dl = $('laws');
    for (const law of LAWS) { const o = document.createElement('option'); o.value = law; dl.appendChild(o); }
    $('law-form').addEventListener('submit', (ev) => {
      ev.preventDefault();
      const law = $('law').value.trim();
      request('controller := ' + law, 'live/set_parameter',
        { node: state.cfg.controller_node, name: 'controller', value: law });
    });
    $('limit-form').addEventListener('submit', (ev) => {
      ev.preventDefault();
      const v = Number($('limit').value);
      request('current_limit := ' + $('limit').value, 'live/set_parameter',
        { node: state.cfg.controller_node, name: 'current_limit', value: v });
    });
    $('reset').addEventListener('click', () => request('reset', 'live/reset', { controller: true }));
  }

  function subscribe(client, ns) {
    client.subscribe(ns + '/plant_state', (m) => {
      tables.position.add(stampS(m.header), { 0: m.position });
      tables.current.add(stampS(m.header), { 0: m.current });
    });
    client.subscribe(ns + '/reference', (m) => tables.position.add(stampS(m.header), { 1: m.r }));
    client.subscribe(ns + '/controller_state', (m) => {
      tables.current.add(stampS(m.header), { 1: m.output });
      tables.error.add(stampS(m.header), { 0: m.e1 });
    });
    client.subscribe(state.cfg.loop_channel, showLoop);
  }

  async function start() {
    state.cfg = await (await fetch('config.json')).json();
    const ns = state.cfg.namespace.replace(/\/$/, '');
    $('ns').textContent = ns;
    $('rate').textContent = String(state.cfg.rate);
    makeChart('position');
    makeChart('current', ['+limit', '−limit']);
    makeChart('error');
    wireControls();
    const url = 'ws://' + location.hostname + ':' + state.cfg.ws_port;
    state.client = new window.EhssFoxglove.Client(url, {
      onState: (s) => { $('conn').textContent = s + ' (' + url + ')'; $('conn').className = 'state ' + s; },
    });
    subscribe(state.client, ns);
    requestAnimationFrame(redraw);
  }

  start().catch((e) => say('dashboard failed to start: ' + e.message, 'refused'));
})();
