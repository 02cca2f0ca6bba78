// @ts-check
// REST and WebSocket access to the Tendril server. Every failed request becomes an ApiError whose
// message is the server's own words (FastAPI's 422 details are flattened to "field: reason").

const params = new URLSearchParams(location.search);
export const token = params.get("token");

/** The 3-D view's page on this port: viser's client, told (its ``websocket`` parameter) to
 * connect to the bridged socket ``/viser/ws`` with the console's token and this page's client
 * id (``page``: a replay is shown in this page's view only). */
export function viserUrl(path, page = null) {
  const proto = location.protocol === "https:" ? "wss" : "ws";
  const q = new URLSearchParams();
  if (token) q.set("token", token);
  if (page) q.set("page", page);
  const qs = q.toString() ? `?${q}` : "";
  const ws = `${proto}://${location.host}/viser/ws${qs}`;
  return `${path}?fixedDpr=0.5&websocket=${encodeURIComponent(ws)}`;
}

export class ApiError extends Error {
  constructor(status, message, data = null) {
    super(message);
    this.status = status;
    this.data = data; // the error's body (e.g. a refused path's fail_s_mm)
  }
}

function describe(data, text) {
  const d = data && data.detail;
  if (Array.isArray(d)) {
    return d
      .map((e) => {
        const loc = (e.loc || []).filter((x) => x !== "body").join(".");
        return loc ? `${loc}: ${e.msg}` : e.msg;
      })
      .join("; ");
  }
  if (typeof d === "string") return d;
  return text || "request failed";
}

export class Api {
  constructor() {
    this.clientId = null;
    this.secret = null; // issued by the server to this client (its WebSocket hello)
  }

  /** @param {boolean} json @returns {Record<string, string>} */
  headers(json) {
    /** @type {Record<string, string>} */
    const h = {};
    if (json) h["Content-Type"] = "application/json";
    if (this.clientId) h["X-Tendril-Client"] = this.clientId;
    if (this.secret) h["X-Tendril-Secret"] = this.secret;
    if (token) h.Authorization = `Bearer ${token}`;
    return h;
  }

  /** @param {string} method @param {string} path @param {unknown} [body] */
  async call(method, path, body) {
    /** @type {RequestInit} */
    const init = { method, headers: this.headers(body !== undefined) };
    if (body !== undefined) init.body = JSON.stringify(body);
    let r;
    try {
      r = await fetch(`/api${path}`, init);
    } catch (e) {
      throw new ApiError(0, `server unreachable (${e.message})`);
    }
    const text = await r.text();
    let data = null;
    try {
      data = text ? JSON.parse(text) : null;
    } catch {
      data = null;
    }
    if (!r.ok) throw new ApiError(r.status, describe(data, text), data);
    return data;
  }

  get(path) { return this.call("GET", path); }
  post(path, body) { return this.call("POST", path, body); }
  put(path, body) { return this.call("PUT", path, body); }
  del(path) { return this.call("DELETE", path); }

  async download(path, filename) {
    const r = await fetch(`/api${path}`, { headers: this.headers(false) });
    if (!r.ok) throw new ApiError(r.status, describe(await r.json().catch(() => null), r.statusText));
    const url = URL.createObjectURL(await r.blob());
    const a = document.createElement("a");
    a.href = url;
    a.download = filename;
    document.body.append(a);
    a.click();
    a.remove();
    setTimeout(() => URL.revokeObjectURL(url), 10_000);
  }
}

/** @typedef {import("./telemetry.js").ServerMessage} ServerMessage */
/**
 * A handler per message type (each gets that type's message), and the socket's open and close.
 * @typedef {{ [K in ServerMessage["type"]]?: (m: Extract<ServerMessage, { type: K }>) => void }
 *   & { open?: () => void, close?: (ev: CloseEvent) => void }} LinkHandlers
 */

// One WebSocket, reconnecting with back-off. Handlers: hello, resumed, telemetry, event, reply,
// error (the server's messages, server/ws_messages.py), open, close.
export class Link {
  /** @param {LinkHandlers} handlers */
  constructor(handlers) {
    this.handlers = handlers;
    this.ws = null;
    this.backoff = 250;
    this.connect();
  }

  connect() {
    const proto = location.protocol === "https:" ? "wss" : "ws";
    const q = new URLSearchParams();
    if (token) q.set("token", token);
    // the operator's name (given at Take control, remembered in the tab; or ?name=), shown to others
    const name = sessionStorage.getItem("tendril.name") || params.get("name");
    if (name) q.set("name", name);
    const qs = q.toString() ? `?${q}` : "";
    const ws = new WebSocket(`${proto}://${location.host}/ws${qs}`);
    this.ws = ws;
    ws.onopen = () => {
      this.backoff = 250;
      this.handlers.open?.();
    };
    ws.onmessage = (ev) => {
      /** @type {ServerMessage} */
      let m;
      try {
        m = JSON.parse(ev.data);
      } catch {
        return;
      }
      const handle = /** @type {((m: ServerMessage) => void) | undefined} */ (this.handlers[m.type]);
      handle?.(m);
    };
    ws.onclose = (ev) => {
      this.handlers.close?.(ev);
      setTimeout(() => this.connect(), this.backoff);
      this.backoff = Math.min(this.backoff * 2, 4000);
    };
  }

  send(msg) {
    if (this.ws && this.ws.readyState === WebSocket.OPEN) this.ws.send(JSON.stringify(msg));
  }
}
