// @ts-check
// The sessions table: every recorded session with its metadata, download (.mcap), replay, delete.

const size = (b) => (b > 2 ** 20 ? `${(b / 2 ** 20).toFixed(1)} MB` : `${(b / 1024).toFixed(0)} kB`);

export class Sessions {
  constructor(table, api, hooks) {
    this.body = table.tBodies[0];
    this.api = api;
    this.hooks = hooks;
    this.busy = false;
  }

  async refresh() {
    let list;
    try {
      list = await this.api.get("/sessions");
    } catch (e) {
      this.hooks.error(`sessions: ${e.message}`);
      return;
    }
    this.body.innerHTML = "";
    if (!list.length) {
      const tr = this.body.insertRow();
      tr.insertCell().textContent = "no sessions yet: every armed run is recorded";
      tr.cells[0].colSpan = 5;
      tr.cells[0].className = "muted";
      return;
    }
    for (const s of list) {
      const tr = this.body.insertRow();
      tr.dataset.uid = s.uid;
      tr.className = s.active ? "active" : "";
      const name = tr.insertCell();
      name.className = "uid";
      // the uid (20261225T125101-f2bc88) breaks after its date and before its suffix: the table
      // fits its panel at 1280 px, and nothing of it is scrolled out of sight
      name.append(...s.uid.split(/(?<=T)|(?=-)/).flatMap((part, i) => (i ? [document.createElement("wbr"), part] : [part])));
      name.title = `operator ${s.operator}\nstarted ${s.start_time}\nstopped ${s.stop_time || "—"}\n${s.reason || ""}`;
      const st = tr.insertCell();
      st.textContent = s.active ? "● recording" : s.exit_status || "";
      st.title = s.reason || "";
      const run = tr.insertCell();
      run.className = "run";
      const r = s.run_summary;
      if (r) {
        const pred = r.predicted_max_error_mm == null ? "" : ` (pred. ${r.predicted_max_error_mm.toFixed(2)})`;
        const err = r.max_error_mm == null ? "—" : `${r.mean_error_mm.toFixed(2)}/${r.max_error_mm.toFixed(2)} mm${pred}`;
        run.textContent = `${err} · ${r.duration_s.toFixed(1)} s${r.alarm_count ? ` · ${r.alarm_count} alarm${r.alarm_count > 1 ? "s" : ""}` : ""}`;
        const near = Object.entries(r.closest_mm || {}).map(([k, d]) => `${k} ${d.toFixed(1)} mm`).join(", ");
        run.title = `${r.end} (${r.mode}): tracking error mean / max${pred ? " (Apply's predicted max)" : ""}${near ? `\nclosest approach: ${near}` : ""}${r.alarms.length ? `\nalarms:\n${r.alarms.join("\n")}` : ""}`;
      }
      tr.insertCell().textContent = size(s.size_bytes);
      const act = tr.insertCell();
      act.append(
        this.button("⤓", "download", () => this.api.download(`/sessions/${s.uid}/download`, s.file), false, "download the recording (MCAP)"),
        this.button("▶", "replay", () => this.replay(s.uid), s.active, "replay it in this page"),
        this.button("✕", "delete", () => this.remove(s.uid), s.active || !this.hooks.canDelete(), "delete the recording"),
      );
    }
  }

  /** The sizes of the sessions still recording, in place (the table is not rebuilt: a hover or
   * a focused button stays). */
  async refreshSizes() {
    const rows = [...this.body.rows].filter((r) => r.classList.contains("active"));
    if (!rows.length) return;
    let list;
    try {
      list = await this.api.get("/sessions");
    } catch {
      return;
    }
    const by = new Map(list.map((s) => [s.uid, s]));
    for (const r of rows) {
      const s = by.get(r.dataset.uid);
      if (!s || !s.active) return this.refresh(); // it ended meanwhile: the whole table
      r.cells[3].textContent = size(s.size_bytes);
    }
  }

  button(label, cls, fn, disabled = false, what = "") {
    const b = document.createElement("button");
    b.textContent = label;
    b.className = `${cls} icon`;
    b.title = what;
    b.setAttribute("aria-label", what);
    b.disabled = disabled;
    b.onclick = () => fn().catch((e) => this.hooks.error(e.message));
    return b;
  }

  async replay(uid) {
    if (this.busy) return;
    this.busy = true;
    try {
      const rep = await this.api.get(`/sessions/${uid}/replay?hz=30`);
      this.hooks.replay(rep);
    } finally {
      this.busy = false;
    }
  }

  async remove(uid) {
    if (!confirm(`Delete session ${uid} and its recording?`)) return;
    await this.api.del(`/sessions/${uid}`);
    await this.refresh();
  }
}
