// Canvas drawing of one arena pane, to scale from the episode's `arena` (world y up).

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
};

const TRAIL_LEN = 15;

export class ArenaView {
  /** @param {HTMLCanvasElement} canvas */
  constructor(canvas) {
    this.canvas = canvas;
    this.ctx = canvas.getContext('2d');
    this.arena = null;
    this.schema = null;
    this.last = null; // { frame, trails }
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

  redraw() {
    const { canvas, ctx, arena } = this;
    const aspect = arena ? (arena.y_bounds[1] - arena.y_bounds[0]) / (arena.x_bounds[1] - arena.x_bounds[0]) : 0.8;
    // As wide as the pane allows, but no taller than what leaves room for the controls below.
    const parent = canvas.parentElement;
    const availW = parent ? parent.clientWidth - 12 : 600;
    const maxH = Math.max(260, window.innerHeight - 300);
    const cssW = Math.max(120, Math.floor(Math.min(availW, maxH / aspect)));
    const cssH = Math.round(cssW * aspect);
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
    const s = Math.min(cssW / (x1 - x0), cssH / (y1 - y0));
    const ox = (cssW - s * (x1 - x0)) / 2;
    const oy = (cssH - s * (y1 - y0)) / 2;
    const X = (x) => ox + (x - x0) * s;
    const Y = (y) => oy + (y1 - y) * s;
    const tf = { X, Y, s };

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

    if (this.last) this.drawOverlay(this.last.frame, cssW, cssH);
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
    const targetGroup = this.schema && this.schema.groups.find((g) => g.choices.length > 0 && g.choices.every((c) => c.opponent !== null && c.opponent !== undefined));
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
      const label = (a.team === 'defender' ? 'D' : 'A') + (a.index + 1);
      text(ctx, label, cx + r + 3, cy - r - 2, { color: a.alive ? color : COLORS.dead, size: 11, bold: true });
    }
  }

  drawOverlay(frame, w, h) {
    const { ctx, arena } = this;
    const label = `step ${frame.step}${arena && arena.max_steps ? ` / ${arena.max_steps}` : ''}`;
    ctx.font = '600 12px system-ui, sans-serif';
    ctx.fillStyle = 'rgba(0,0,0,0.55)';
    ctx.fillRect(6, 6, ctx.measureText(label).width + 12, 22);
    text(ctx, label, 12, 21, { color: COLORS.text, size: 12, bold: true });
    if (!frame.live) {
      const x = w - 78;
      ctx.fillStyle = 'rgba(120, 90, 220, 0.85)';
      ctx.fillRect(x, 6, 72, 22);
      text(ctx, 'REPLAY', x + 36, 21, { align: 'center', color: '#fff', size: 12, bold: true });
    }
    if (frame.outcome) {
      const o = frame.outcome;
      const words = { fort_reached: 'fort reached', all_tagged: 'all attackers tagged', time_limit: 'time limit' }[o.outcome] || o.outcome;
      const msg = `${o.defenders_win ? 'Defenders win' : 'Attackers win'}: ${words} (step ${frame.step})`;
      const bh = 40;
      ctx.fillStyle = o.defenders_win ? 'rgba(30, 120, 60, 0.72)' : 'rgba(150, 40, 40, 0.72)';
      ctx.fillRect(0, h / 2 - bh / 2, w, bh);
      text(ctx, msg, w / 2, h / 2 + 6, { align: 'center', color: '#fff', size: 17, bold: true });
    }
  }
}

function text(ctx, str, x, y, { align = 'left', color = '#fff', size = 12, bold = false } = {}) {
  ctx.font = `${bold ? '600 ' : ''}${size}px system-ui, sans-serif`;
  ctx.textAlign = align;
  ctx.fillStyle = color;
  ctx.fillText(str, x, y);
  ctx.textAlign = 'left';
}

export function argmax(xs) {
  let best = -1;
  let bv = -Infinity;
  xs.forEach((v, i) => {
    if (v > bv) {
      bv = v;
      best = i;
    }
  });
  return best;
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
