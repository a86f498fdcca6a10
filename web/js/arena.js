// Canvas drawing of one arena pane, to scale from the episode's `arena` (world y up), under a
// strip (the gutter) that holds the step badge, the replay badge and the outcome banner, so that
// none of them covers the field. Agent labels are placed where they stay inside the field and off
// the agents. `layout` keeps what the last drawing put where (CSS pixels), for hit tests and the
// browser test.
//
//   const view = new ArenaView(canvas);
//   view.setEpisode(episode.arena, episode.schema);
//   view.draw(frame, history); view.setSelected(1);
//   view.defenderAt(event.offsetX, event.offsetY); // defender index under a point, or null

import { argmax, designatingGroup } from './schema.js';

const COLORS = {
  floor: '#10161d',
  grid: 'rgba(255,255,255,0.045)',
  wall: '#3a4654',
  fort: 'rgba(240, 190, 70, 0.22)',
  fortEdge: '#f0be46',
  defender: '#3ecf6e',
  attacker: '#f0524f',
  dead: '#7b8591',
  cone: 'rgba(62, 207, 110, 0.07)',
  coneEdge: 'rgba(62, 207, 110, 0.28)',
  coneTag: 'rgba(62, 207, 110, 0.2)',
  target: 'rgba(62, 207, 110, 0.45)',
  hit: '#ffe066',
  text: '#d9e1ea',
  gutter: '#0d1319',
  selected: '#ffffff',
};

const TRAIL_LEN = 15;
/** Height of the strip above the field (CSS px). */
export const GUTTER = 30;
const LABEL_FONT = 11;

export class ArenaView {
  /** @param {HTMLCanvasElement} canvas */
  constructor(canvas) {
    this.canvas = canvas;
    this.ctx = canvas.getContext('2d');
    this.arena = null;
    this.schema = null;
    this.last = null; // { frame, trails }
    /** The selected defender, ringed, or null. */
    this.selected = null;
    /** Where the last drawing put things: field, gutter items, agents and labels (CSS px). */
    this.layout = null;
    this.resizeObserver = new ResizeObserver(() => this.redraw());
    this.resizeObserver.observe(canvas.parentElement || canvas);
  }

  /** A new episode: geometry and concept layout. Clears the picture. */
  setEpisode(arena, schema) {
    this.arena = arena;
    this.schema = schema;
    this.last = null;
    this.canvas.dataset.step = '-1';
    this.redraw();
  }

  /** Draws a frame; `history` holds earlier frames of the pane (by step) for the trails. */
  draw(frame, history) {
    const trails = buildTrails(frame, history);
    this.last = { frame, trails };
    this.redraw();
    this.canvas.dataset.step = String(frame.step);
    this.canvas.dataset.live = String(frame.live);
    this.canvas.dataset.outcome = frame.outcome ? frame.outcome.outcome : '';
  }

  /** Rings a defender (null: none). */
  setSelected(d) {
    if (this.selected === d) return;
    this.selected = d;
    this.redraw();
  }

  /** The index of the living or tagged defender drawn under a point (CSS px), or null. */
  defenderAt(x, y) {
    const l = this.layout;
    if (!l) return null;
    let best = null;
    let bestD = Infinity;
    for (const a of l.agents) {
      if (a.team !== 'defender') continue;
      const d = Math.hypot(a.x - x, a.y - y);
      if (d <= Math.max(a.r * 2, 14) && d < bestD) {
        best = a.index;
        bestD = d;
      }
    }
    return best;
  }

  redraw() {
    const { canvas, ctx, arena } = this;
    const aspect = arena ? (arena.y_bounds[1] - arena.y_bounds[0]) / (arena.x_bounds[1] - arena.x_bounds[0]) : 0.8;
    // As wide as the pane allows, but no taller than what leaves room for the controls below.
    const parent = canvas.parentElement;
    const availW = parent ? parent.clientWidth - 12 : 600;
    const maxH = Math.max(260, window.innerHeight - 330);
    const cssW = Math.max(120, Math.floor(Math.min(availW, maxH / aspect)));
    const fieldH = Math.round(cssW * aspect);
    const cssH = fieldH + GUTTER;
    canvas.style.width = `${cssW}px`;
    canvas.style.height = `${cssH}px`;
    const dpr = window.devicePixelRatio || 1;
    const w = Math.max(1, Math.round(cssW * dpr));
    const h = Math.max(1, Math.round(cssH * dpr));
    if (canvas.width !== w || canvas.height !== h) {
      canvas.width = w;
      canvas.height = h;
    }
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    ctx.clearRect(0, 0, cssW, cssH);
    if (!arena) {
      ctx.fillStyle = COLORS.floor;
      ctx.fillRect(0, 0, cssW, cssH);
      text(ctx, 'waiting for an episode…', cssW / 2, cssH / 2, { align: 'center', color: COLORS.dead, size: 14 });
      return;
    }
    const [x0, x1] = arena.x_bounds;
    const [y0, y1] = arena.y_bounds;
    const s = Math.min(cssW / (x1 - x0), fieldH / (y1 - y0));
    const ox = (cssW - s * (x1 - x0)) / 2;
    const oy = GUTTER + (fieldH - s * (y1 - y0)) / 2;
    const X = (x) => ox + (x - x0) * s;
    const Y = (y) => oy + (y1 - y) * s;
    const tf = { X, Y, s };
    const field = { x: X(x0), y: Y(y1), w: s * (x1 - x0), h: s * (y1 - y0) };
    this.layout = { width: cssW, height: cssH, field, badges: [], banner: null, agents: [], labels: [] };
    ctx.fillStyle = COLORS.gutter;
    ctx.fillRect(0, 0, cssW, GUTTER);

    // Floor, grid, walls.
    ctx.fillStyle = COLORS.floor;
    ctx.fillRect(X(x0), Y(y1), s * (x1 - x0), s * (y1 - y0));
    ctx.strokeStyle = COLORS.grid;
    ctx.lineWidth = 1;
    ctx.beginPath();
    for (let gx = Math.ceil(x0 / 0.2) * 0.2; gx < x1; gx += 0.2) {
      ctx.moveTo(X(gx), Y(y0));
      ctx.lineTo(X(gx), Y(y1));
    }
    for (let gy = Math.ceil(y0 / 0.2) * 0.2; gy < y1; gy += 0.2) {
      ctx.moveTo(X(x0), Y(gy));
      ctx.lineTo(X(x1), Y(gy));
    }
    ctx.stroke();

    ctx.save();
    ctx.beginPath();
    ctx.rect(X(x0), Y(y1), s * (x1 - x0), s * (y1 - y0));
    ctx.clip();

    // Fort.
    ctx.beginPath();
    ctx.arc(X(arena.fort_center[0]), Y(arena.fort_center[1]), arena.fort_radius * s, 0, Math.PI * 2);
    ctx.fillStyle = COLORS.fort;
    ctx.fill();
    ctx.lineWidth = 2;
    ctx.strokeStyle = COLORS.fortEdge;
    ctx.stroke();
    text(ctx, 'FORT', X(arena.fort_center[0]), Y(arena.fort_center[1] - arena.fort_radius * 0.55), {
      align: 'center',
      color: COLORS.fortEdge,
      size: 10,
    });

    if (this.last) this.drawFrame(this.last.frame, this.last.trails, tf);
    ctx.restore();

    ctx.lineWidth = 2;
    ctx.strokeStyle = COLORS.wall;
    ctx.strokeRect(X(x0), Y(y1), s * (x1 - x0), s * (y1 - y0));

    if (this.last) {
      this.drawLabels(this.last.frame, field);
      this.drawGutter(this.last.frame, cssW);
    }
  }

  drawFrame(frame, trails, { X, Y, s }) {
    const { ctx, arena } = this;
    const r = arena.agent_radius * s;
    const agents = frame.agents;

    // Trails.
    agents.forEach((a, i) => {
      const t = trails[i];
      if (!t || t.length < 2) return;
      const color = a.team === 'defender' ? COLORS.defender : COLORS.attacker;
      for (let k = 1; k < t.length; k++) {
        ctx.globalAlpha = 0.06 + 0.4 * (k / t.length);
        ctx.strokeStyle = color;
        ctx.lineWidth = Math.max(1.5, r * 0.35);
        ctx.beginPath();
        ctx.moveTo(X(t[k - 1][0]), Y(t[k - 1][1]));
        ctx.lineTo(X(t[k][0]), Y(t[k][1]));
        ctx.stroke();
      }
      ctx.globalAlpha = 1;
    });

    // Tag cones of living defenders.
    for (const a of agents) {
      if (a.team !== 'defender' || !a.alive) continue;
      const cx = X(a.pos[0]);
      const cy = Y(a.pos[1]);
      const h = a.heading;
      const half = arena.tag_half_angle;
      ctx.beginPath();
      ctx.moveTo(cx, cy);
      // World angle θ is canvas angle -θ (y flips).
      ctx.arc(cx, cy, arena.tag_range * s, -h - half, -h + half);
      ctx.closePath();
      ctx.fillStyle = a.action === 'tag' ? COLORS.coneTag : COLORS.cone;
      ctx.fill();
      ctx.lineWidth = 1;
      ctx.strokeStyle = COLORS.coneEdge;
      ctx.stroke();
    }

    // Each defender's applied choice of every group whose choices designate an opponent (the
    // schema's `choice.opponent`: Target's), as a dashed line to that attacker.
    const targetGroup = designatingGroup(this.schema);
    const attackers = agents.filter((a) => a.team === 'attacker');
    if (targetGroup) {
      ctx.setLineDash([4, 5]);
      for (const d of frame.defenders || []) {
        const me = agents.find((a) => a.team === 'defender' && a.index === d.index);
        if (!me || !me.alive) continue;
        const nodes = d.applied.slice(targetGroup.offset, targetGroup.offset + targetGroup.len);
        const choice = targetGroup.choices[argmax(nodes)];
        const tgt = choice && attackers.find((a) => a.index === choice.opponent);
        if (!tgt || !tgt.alive) continue;
        ctx.strokeStyle = COLORS.target;
        ctx.lineWidth = 1.2;
        ctx.beginPath();
        ctx.moveTo(X(me.pos[0]), Y(me.pos[1]));
        ctx.lineTo(X(tgt.pos[0]), Y(tgt.pos[1]));
        ctx.stroke();
      }
      ctx.setLineDash([]);
    }

    // Tags of the step that led here.
    agents.forEach((a) => {
      if (a.tag && typeof a.tag === 'object' && 'hit' in a.tag) {
        const v = agents[a.tag.hit];
        if (!v) return;
        ctx.strokeStyle = COLORS.hit;
        ctx.lineWidth = 3;
        ctx.beginPath();
        ctx.moveTo(X(a.pos[0]), Y(a.pos[1]));
        ctx.lineTo(X(v.pos[0]), Y(v.pos[1]));
        ctx.stroke();
      } else if (a.tag === 'miss') {
        ctx.strokeStyle = 'rgba(255,224,102,0.5)';
        ctx.lineWidth = 1.5;
        ctx.beginPath();
        ctx.arc(X(a.pos[0]), Y(a.pos[1]), r * 1.7, 0, Math.PI * 2);
        ctx.stroke();
      }
    });

    // Agents.
    for (const a of agents) {
      const cx = X(a.pos[0]);
      const cy = Y(a.pos[1]);
      const color = a.team === 'defender' ? COLORS.defender : COLORS.attacker;
      ctx.beginPath();
      ctx.arc(cx, cy, r, 0, Math.PI * 2);
      if (a.alive) {
        ctx.fillStyle = color;
        ctx.fill();
        ctx.lineWidth = 1.5;
        ctx.strokeStyle = 'rgba(0,0,0,0.5)';
        ctx.stroke();
      } else {
        ctx.lineWidth = 2;
        ctx.strokeStyle = COLORS.dead;
        if (a.obstacle) ctx.setLineDash([3, 3]);
        ctx.stroke();
        ctx.setLineDash([]);
      }
      // Heading.
      ctx.strokeStyle = a.alive ? '#ffffff' : COLORS.dead;
      ctx.lineWidth = 2;
      ctx.beginPath();
      ctx.moveTo(cx, cy);
      ctx.lineTo(cx + Math.cos(a.heading) * r * 1.9, cy - Math.sin(a.heading) * r * 1.9);
      ctx.stroke();
      if (a.team === 'defender' && a.index === this.selected) {
        ctx.strokeStyle = COLORS.selected;
        ctx.lineWidth = 1.5;
        ctx.setLineDash([2, 3]);
        ctx.beginPath();
        ctx.arc(cx, cy, r + 5, 0, Math.PI * 2);
        ctx.stroke();
        ctx.setLineDash([]);
      }
      this.layout.agents.push({ team: a.team, index: a.index, alive: a.alive, x: cx, y: cy, r });
    }
  }

  /**
   * Each agent's name (D1, A2) beside it: at the first of eight places around it that lies inside
   * the field and covers no agent and no label already placed (or, in a crowd, the place that
   * covers the least), drawn on a dark halo. Labels come after the agents, outside the field's
   * clip, so that none is cut at a wall.
   */
  drawLabels(frame, field) {
    const { ctx } = this;
    ctx.font = `600 ${LABEL_FONT}px system-ui, sans-serif`;
    const placed = [];
    for (const a of this.layout.agents) {
      const str = (a.team === 'defender' ? 'D' : 'A') + (a.index + 1);
      const w = ctx.measureText(str).width + 2;
      const box = placeLabel(a, w, LABEL_FONT + 2, field, this.layout.agents, placed);
      placed.push(box);
      const color = a.alive ? (a.team === 'defender' ? COLORS.defender : COLORS.attacker) : COLORS.dead;
      ctx.lineWidth = 3;
      ctx.strokeStyle = 'rgba(8, 12, 16, 0.85)';
      ctx.lineJoin = 'round';
      ctx.strokeText(str, box.x + 1, box.y + box.h - 3);
      ctx.fillStyle = color;
      ctx.fillText(str, box.x + 1, box.y + box.h - 3);
      this.layout.labels.push({ label: str, team: a.team, index: a.index, ...box });
    }
  }

  /** The strip above the field: step badge (left), replay badge (right), outcome banner (between). */
  drawGutter(frame, w) {
    const { ctx, arena } = this;
    const l = this.layout;
    if (frame.outcome) {
      const o = frame.outcome;
      ctx.fillStyle = o.defenders_win ? 'rgba(30, 120, 60, 0.9)' : 'rgba(150, 40, 40, 0.9)';
      ctx.fillRect(0, 0, w, GUTTER - 2);
      l.banner = { x: 0, y: 0, w, h: GUTTER - 2, text: outcomeBanner(frame) };
    }
    const label = `step ${frame.step}${arena && arena.max_steps ? ` / ${arena.max_steps}` : ''}`;
    ctx.font = '600 12px system-ui, sans-serif';
    const bw = ctx.measureText(label).width + 12;
    ctx.fillStyle = 'rgba(0,0,0,0.55)';
    ctx.fillRect(4, 4, bw, 20);
    text(ctx, label, 10, 18, { color: COLORS.text, size: 12, bold: true });
    l.badges.push({ what: 'step', x: 4, y: 4, w: bw, h: 20 });
    let right = w - 4;
    if (!frame.live) {
      right -= 72;
      ctx.fillStyle = 'rgba(120, 90, 220, 0.95)';
      ctx.fillRect(right, 4, 72, 20);
      text(ctx, 'REPLAY', right + 36, 18, { align: 'center', color: '#fff', size: 12, bold: true });
      l.badges.push({ what: 'replay', x: right, y: 4, w: 72, h: 20 });
    }
    if (l.banner) {
      // Centred between the badges; smaller when the pane is narrow.
      const mid = (4 + bw + right) / 2;
      const room = right - (4 + bw) - 12;
      let size = 15;
      ctx.font = `600 ${size}px system-ui, sans-serif`;
      while (size > 10 && ctx.measureText(l.banner.text).width > room) {
        size -= 1;
        ctx.font = `600 ${size}px system-ui, sans-serif`;
      }
      text(ctx, l.banner.text, mid, GUTTER / 2 + size / 2 - 2, { align: 'center', color: '#fff', size, bold: true });
    }
  }
}

/** The outcome banner's words, such as "Defenders win: all attackers tagged (step 41)". */
export function outcomeBanner(frame) {
  const o = frame.outcome;
  if (!o) return '';
  const words = { fort_reached: 'fort reached', all_tagged: 'all attackers tagged', time_limit: 'time limit' }[o.outcome] || o.outcome;
  return `${o.defenders_win ? 'Defenders win' : 'Attackers win'}: ${words} (step ${frame.step})`;
}

const overlaps = (a, b) => a.x < b.x + b.w && b.x < a.x + a.w && a.y < b.y + b.h && b.y < a.y + a.h;

/** How much of a circle {x, y, r} a box covers, roughly: 1 when they meet, else 0. */
function coversCircle(box, c) {
  const nx = Math.max(box.x, Math.min(c.x, box.x + box.w));
  const ny = Math.max(box.y, Math.min(c.y, box.y + box.h));
  return Math.hypot(nx - c.x, ny - c.y) < c.r ? 1 : 0;
}

/**
 * Where to put a w × h label of the agent at {x, y, r}: the first of eight places around it that
 * fits inside `field` and covers no agent and no box of `placed`; else the one that covers the
 * fewest. The box returned is always inside the field. `crowded` says no place was free.
 */
export function placeLabel(agent, w, h, field, agents, placed) {
  const { x, y, r } = agent;
  const g = 3;
  const spots = [
    [x + r + g, y - r - h + 2], // upper right
    [x + r + g, y + r - 2], // lower right
    [x - r - g - w, y - r - h + 2], // upper left
    [x - r - g - w, y + r - 2], // lower left
    [x - w / 2, y - r - g - h], // above
    [x - w / 2, y + r + g], // below
    [x + r + g, y - h / 2], // right
    [x - r - g - w, y - h / 2], // left
  ];
  let best = null;
  for (const [sx, sy] of spots) {
    const box = {
      x: Math.max(field.x + 1, Math.min(sx, field.x + field.w - w - 1)),
      y: Math.max(field.y + 1, Math.min(sy, field.y + field.h - h - 1)),
      w,
      h,
    };
    let cost = 0;
    for (const c of agents) cost += coversCircle(box, c) * 2;
    for (const p of placed) if (overlaps(box, p)) cost += 1;
    if (cost === 0) return { ...box, crowded: false };
    if (!best || cost < best.cost) best = { ...box, cost };
  }
  const { cost: _cost, ...box } = best;
  return { ...box, crowded: true };
}

function text(ctx, str, x, y, { align = 'left', color = '#fff', size = 12, bold = false } = {}) {
  ctx.font = `${bold ? '600 ' : ''}${size}px system-ui, sans-serif`;
  ctx.textAlign = align;
  ctx.fillStyle = color;
  ctx.fillText(str, x, y);
  ctx.textAlign = 'left';
}

/** Per agent, the positions of the last TRAIL_LEN frames up to this one (oldest first). */
function buildTrails(frame, history) {
  const trails = frame.agents.map(() => []);
  if (!history) return trails;
  for (let st = Math.max(0, frame.step - TRAIL_LEN + 1); st < frame.step; st++) {
    const f = history.get(st);
    if (!f) continue;
    f.agents.forEach((a, i) => {
      if (trails[i]) trails[i].push(a.pos);
    });
  }
  frame.agents.forEach((a, i) => trails[i].push(a.pos));
  return trails;
}
