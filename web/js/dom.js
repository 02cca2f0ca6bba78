// @ts-check
// DOM helpers shared by the page's modules.

/**
 * The element with this id. The page looks up its controls by id (inputs, buttons, selects,
 * the iframe): typed as an input, the widest of them, so that `value`, `disabled`, `files`,
 * `max` and `src` check; `null` is not expected (index.html has every id, the browser tests
 * open every panel).
 * @param {string} id
 * @returns {HTMLInputElement}
 */
export const $ = (id) => /** @type {HTMLInputElement} */ (document.getElementById(id));

/**
 * Every element the selector matches, as HTML elements (buttons, links: `dataset`,
 * `onclick`, `disabled`).
 * @param {string} selector
 * @param {ParentNode} [root]
 * @returns {HTMLButtonElement[]}
 */
export const all = (selector, root = document) =>
  /** @type {HTMLButtonElement[]} */ ([...root.querySelectorAll(selector)]);
// Set text or class only when it changes: a write of the same value still invalidates style and
// layout, and the status bar and hints are rewritten several times a second.
/** @param {Element} el @param {string} text */
export const setText = (el, text) => {
  if (el.textContent !== text) el.textContent = text;
};
/** @param {Element} el @param {string} cls */
export const setClass = (el, cls) => {
  if (el.className !== cls) el.className = cls;
};
