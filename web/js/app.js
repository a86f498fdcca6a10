// The dashboard's wiring: the socket feeds the store, the store's events feed the panels, and
// every change of the frames on screen redraws the panels that show them once per animation frame.
// Each panel owns its part of index.html; see web/README.md for the module map.

import * as P from './protocol.js';
import { $, coalesced, Toasts } from './dom.js';
import { Socket } from './socket.js';
import { Store } from './store.js';
import { Controls } from './controls.js';
import { Panes } from './panes.js';
import { Timeline } from './timeline.js';
import { TwinPanel } from './twin.js';
import { ErrorsPanel } from './errors.js';
import { OraclePanel } from './oracle.js';
import { OverridesPanel } from './overrides.js';
import { DefenderPanel } from './concepts.js';
import { BatchPanel } from './batch.js';
import { BranchesPanel } from './branches.js';
import { installKeyboard } from './keyboard.js';
import { ArenaSummary } from './summary.js';
import { UrlSync } from './urlstate.js';

const toasts = new Toasts($('toasts'));
const notify = (code, message, opts) => toasts.show(code, message, opts);
const store = new Store();
const socket = new Socket({ statusEl: $('status'), onMessage: (msg) => store.handle(msg), notify });
const send = (build) => socket.send(build);

store.on('hello', (m) => socket.ready(m.limits));
store.on('error', (m) => notify(m.code, m.message));

const controls = new Controls({ store, send, notify });
// A defender is selected from the roster or from an arena: both show it.
let defenders = null;
const panes = new Panes(store, { onSelect: (d) => defenders.select(d) });
const timeline = new Timeline({ store, send });
const twin = new TwinPanel({ store, send });
const errors = new ErrorsPanel(store);
defenders = new DefenderPanel({ store, send, onSelect: (d) => panes.setSelected(d) });
const summary = new ArenaSummary(store);
new OraclePanel({ store, send });
new OverridesPanel({ store, send });
new BatchPanel({ store, send, notify });
new BranchesPanel({ store, send });
new UrlSync({ store, send, notify });

const render = coalesced(() => {
  panes.render();
  timeline.render();
  controls.render();
  defenders.render();
  twin.render();
  errors.render();
  summary.render();
});
store.on('frame', render);
store.on('forked', render);

installKeyboard({
  togglePlay: () => controls.togglePlay(),
  step: () => controls.step(),
  newEpisode: () => controls.newEpisode(),
  toggleFork: () => twin.toggleFork(),
});

// For debugging from the console, and for the browser test.
window.intervene = { state: store.state, store, socket, send, P, panes, defenders };

errors.render();
socket.connect();
