// @ts-check
// The plots' y scale (pure: no DOM; tests/web/ticks.test.mjs): ticks at round values, at least
// three in a plot's range however short the plot is, labelled with as many decimals as their
// step needs.

/** The round step (1, 2 or 5 × 10ⁿ) nearest above ``raw``. @param {number} raw */
export function niceStep(raw) {
  if (!(raw > 0) || !isFinite(raw)) return 1;
  const p = 10 ** Math.floor(Math.log10(raw));
  const m = raw / p;
  return (m <= 1 ? 1 : m <= 2 ? 2 : m <= 5 ? 5 : 10) * p;
}

/** The multiples of ``step`` within [``min``, ``max``] (k × step from integers: no sum of
 * steps, 9.9 + 0.1 is not 10). @param {number} min @param {number} max @param {number} step */
function multiples(min, max, step) {
  const out = [];
  for (let k = Math.ceil(min / step - 1e-9); k <= Math.floor(max / step + 1e-9); k++) {
    out.push(k === 0 ? 0 : Number((k * step).toPrecision(12)));
  }
  return out;
}

/**
 * Ticks within [``min``, ``max``] at multiples of a round step: about ``count`` of them (at
 * least that many when halving the step gives them, within three halvings), never more than
 * ``most`` (the step grown until they fit: labels that would overlap) unless no round step
 * leaves two, and never fewer than two.
 * @param {number} min
 * @param {number} max
 * @param {number} [count]
 * @param {number} [most]
 * @returns {number[]}
 */
export function yTicks(min, max, count = 3, most = Infinity) {
  if (!isFinite(min) || !isFinite(max) || !(max > min)) return [];
  let step = niceStep((max - min) / count);
  let ticks = multiples(min, max, step);
  for (let k = 0; k < 3 && ticks.length < count; k++) {
    step = niceStep(step / 2.5);
    ticks = multiples(min, max, step);
  }
  while (ticks.length > Math.max(2, most)) {
    step = niceStep(step * 1.5);
    const fewer = multiples(min, max, step);
    if (fewer.length < 2) break; // two labelled values at the least: a scale to read
    ticks = fewer;
  }
  return ticks;
}

/**
 * The ticks' labels: each with the decimals its step needs (0.05 → two), ``unit``-free (the
 * plot's title carries the unit).
 * @param {number[]} ticks
 * @returns {string[]}
 */
export function tickLabels(ticks) {
  if (ticks.length === 0) return [];
  const step = ticks.length > 1 ? Math.abs(ticks[1] - ticks[0]) : Math.abs(ticks[0]) || 1;
  let decimals = 0;
  while (decimals < 6 && Math.abs(Math.round(step * 10 ** decimals) - step * 10 ** decimals) > 1e-6) decimals++;
  return ticks.map((v) => (Math.abs(v) >= 1e4 ? v.toExponential(1) : v.toFixed(decimals)));
}
