// Small DOM helpers shared by the modules.

/** The element with this id. */
export const $ = (id) => document.getElementById(id);

/**
 * Creates an element: h('div', {class: 'x', dataset: {testid: 'y'}, onclick: f}, child, 'text').
 * Attributes starting with "on" become listeners; `dataset` sets data-* attributes.
 */
export function h(tag, attrs = {}, ...children) {
  const el = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (v === undefined || v === null || v === false) continue;
    if (k === 'dataset') Object.assign(el.dataset, v);
    else if (k === 'style' && typeof v === 'object') Object.assign(el.style, v);
    else if (k.startsWith('on') && typeof v === 'function') el.addEventListener(k.slice(2), v);
    else if (k === 'class') el.className = v;
    else if (k in el && typeof v !== 'string') el[k] = v;
    else el.setAttribute(k, v === true ? '' : v);
  }
  for (const c of children.flat()) {
    if (c === null || c === undefined || c === false) continue;
    el.append(c instanceof Node ? c : document.createTextNode(String(c)));
  }
  return el;
}

/** Removes every child. */
export function clear(el) {
  while (el.firstChild) el.removeChild(el.firstChild);
}

/** Formats a number with `digits` decimals, or a dash. */
export function fmt(v, digits = 2) {
  return typeof v === 'number' && Number.isFinite(v) ? v.toFixed(digits) : '–';
}

/** Sets textContent only when it changes (cheap per-frame updates). */
export function setText(el, s) {
  if (el.textContent !== s) el.textContent = s;
}

/** Replaces a select's options, keeping its value when it is still offered. */
export function fillSelect(select, items, label = (x) => x, value = (x) => x) {
  const keep = select.value;
  clear(select);
  for (const it of items) select.append(h('option', { value: value(it) }, label(it)));
  if ([...select.options].some((o) => o.value === keep)) select.value = keep;
}

/** Whether a select offers this value. */
export function offers(select, value) {
  return [...select.options].some((o) => o.value === value);
}

/**
 * Wraps `fn` so that any number of calls before the next animation frame run it once. A timeout
 * backs the animation frame up, since hidden tabs get none.
 */
export function coalesced(fn) {
  let pending = false;
  const run = () => {
    if (!pending) return;
    pending = false;
    fn();
  };
  return () => {
    if (pending) return;
    pending = true;
    requestAnimationFrame(run);
    setTimeout(run, 100);
  };
}

/** Toasts: dismissable messages in a corner. */
export class Toasts {
  constructor(container) {
    this.container = container;
  }

  show(code, message, { timeout = 10000 } = {}) {
    const close = h('button', { class: 'toast-close', title: 'Dismiss', 'aria-label': 'Dismiss' }, '×');
    const el = h(
      'div',
      { class: `toast toast-${code}`, role: 'alert', dataset: { testid: 'toast', code } },
      h('strong', { class: 'toast-code' }, code),
      h('span', { class: 'toast-msg' }, message),
      close,
    );
    const remove = () => el.remove();
    close.addEventListener('click', remove);
    this.container.append(el);
    while (this.container.children.length > 6) this.container.firstChild.remove();
    if (timeout) setTimeout(remove, timeout);
    return el;
  }
}
