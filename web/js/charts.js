// charts.js — small per-frame line charts drawn on <canvas>: one series each, a line at
// the shown frame, part events as marks along the top, and a click that picks a frame.

/** The colour of each kind of part event (charts, timeline and legend). */
export const EVENT_COLORS = { split: '#2a9d8f', merged: '#e76f51', retired: '#6c757d', reseeded: '#d4a017' };

const PAD = { left: 52, right: 10, top: 12, bottom: 18 };

/** A short readable number. */
export function fmt(v) {
  if (!Number.isFinite(v)) return '—';
  if (Number.isInteger(v)) return String(v);
  return Math.abs(v) >= 1000 || Math.abs(v) < 1e-3 ? v.toExponential(2) : v.toPrecision(3);
}

export class Chart {
  /**
   * `values[f]` per result frame; `events`: [{f, kind, text}]; `onPick(f)` on a click.
   */
  constructor(parent, { title, values, events = [], onPick }) {
    Object.assign(this, { title, values, events, onPick, frame: 0 });
    const figure = document.createElement('figure');
    figure.className = 'chart';
    this.caption = document.createElement('figcaption');
    this.canvas = document.createElement('canvas');
    this.canvas.title = `${title}: click to show a frame`;
    figure.append(this.caption, this.canvas);
    parent.append(figure);
    const finite = values.filter(Number.isFinite);
    this.lo = finite.length ? finite.reduce((a, b) => Math.min(a, b)) : 0;
    this.hi = finite.length ? finite.reduce((a, b) => Math.max(a, b)) : 1;
    if (this.hi === this.lo) {
      const d = Math.abs(this.hi) * 0.1 || 1;
      this.hi += d;
      this.lo -= d;
    }
    this.canvas.addEventListener('click', (e) => onPick(this.frameAt(e.offsetX)));
    new ResizeObserver(() => this.draw()).observe(this.canvas);
  }

  x(f, width) {
    const n = this.values.length;
    return PAD.left + (n > 1 ? f / (n - 1) : 0.5) * (width - PAD.left - PAD.right);
  }

  y(v, height) {
    return PAD.top + (1 - (v - this.lo) / (this.hi - this.lo)) * (height - PAD.top - PAD.bottom);
  }

  frameAt(px) {
    const n = this.values.length;
    const width = this.canvas.clientWidth - PAD.left - PAD.right;
    const f = Math.round(((px - PAD.left) / width) * (n - 1));
    return Math.min(n - 1, Math.max(0, f));
  }

  setFrame(f) {
    this.frame = f;
    this.draw();
  }

  draw() {
    const { canvas, values } = this;
    this.caption.textContent = `${this.title}: ${fmt(values[this.frame])}`;
    const w = canvas.clientWidth;
    const h = canvas.clientHeight;
    if (!w || !h) return;
    const dpr = window.devicePixelRatio || 1;
    if (canvas.width !== Math.round(w * dpr) || canvas.height !== Math.round(h * dpr)) {
      canvas.width = Math.round(w * dpr);
      canvas.height = Math.round(h * dpr);
    }
    const ctx = canvas.getContext('2d');
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    ctx.clearRect(0, 0, w, h);

    // Frame: axes and the value range.
    ctx.strokeStyle = '#c9ced6';
    ctx.lineWidth = 1;
    ctx.strokeRect(PAD.left + 0.5, PAD.top + 0.5, w - PAD.left - PAD.right, h - PAD.top - PAD.bottom);
    ctx.fillStyle = '#5f6673';
    ctx.font = '11px system-ui, sans-serif';
    ctx.textAlign = 'right';
    ctx.textBaseline = 'top';
    ctx.fillText(fmt(this.hi), PAD.left - 4, PAD.top);
    ctx.textBaseline = 'bottom';
    ctx.fillText(fmt(this.lo), PAD.left - 4, h - PAD.bottom);
    ctx.textBaseline = 'top';
    ctx.textAlign = 'left';
    ctx.fillText('0', PAD.left, h - PAD.bottom + 3);
    ctx.textAlign = 'right';
    ctx.fillText(String(values.length - 1), w - PAD.right, h - PAD.bottom + 3);

    // The series, with dots while they can be told apart.
    ctx.strokeStyle = '#3866a8';
    ctx.fillStyle = '#3866a8';
    ctx.lineWidth = 1.5;
    ctx.beginPath();
    let pen = false;
    values.forEach((v, f) => {
      if (!Number.isFinite(v)) { pen = false; return; }
      const [px, py] = [this.x(f, w), this.y(v, h)];
      if (pen) ctx.lineTo(px, py); else ctx.moveTo(px, py);
      pen = true;
    });
    ctx.stroke();
    if (values.length <= 80) {
      values.forEach((v, f) => {
        if (!Number.isFinite(v)) return;
        ctx.beginPath();
        ctx.arc(this.x(f, w), this.y(v, h), 2, 0, 2 * Math.PI);
        ctx.fill();
      });
    }

    // Part events: small triangles along the top.
    for (const e of this.events) {
      const px = this.x(e.f, w);
      ctx.fillStyle = EVENT_COLORS[e.kind] || '#000';
      ctx.beginPath();
      ctx.moveTo(px - 4, PAD.top - 8);
      ctx.lineTo(px + 4, PAD.top - 8);
      ctx.lineTo(px, PAD.top);
      ctx.fill();
    }

    // The shown frame.
    const px = Math.round(this.x(this.frame, w)) + 0.5;
    ctx.strokeStyle = '#d0342c';
    ctx.lineWidth = 1;
    ctx.beginPath();
    ctx.moveTo(px, PAD.top);
    ctx.lineTo(px, h - PAD.bottom);
    ctx.stroke();
  }
}
