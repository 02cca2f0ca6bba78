// What the page puts on `window` for the browser tests and benches to read (state.js, main.js):
// its measured rates, the UI state, the API client, the 3-D view's pacing.
interface Window {
  tendril: Record<string, unknown>;
}
