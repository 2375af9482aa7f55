// Small DOM helpers. Every piece of server text goes through textContent (never innerHTML),
// so names, file names and validator messages cannot inject markup.

/**
 * Create an element.
 * @param {string} tag
 * @param {object} [attrs] attributes; `class`, `text`, `dataset`, `style` and `on<event>` are special
 * @param {...(Node|string|number|null|undefined|Array)} children strings become text nodes
 * @returns {HTMLElement}
 */
export function el(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [key, value] of Object.entries(attrs || {})) {
    if (value === undefined || value === null || value === false) continue;
    if (key === 'class') node.className = value;
    else if (key === 'text') node.textContent = String(value);
    else if (key === 'dataset') Object.assign(node.dataset, value);
    else if (key === 'style') Object.assign(node.style, value);
    else if (key.startsWith('on') && typeof value === 'function') node.addEventListener(key.slice(2), value);
    else if (value === true) node.setAttribute(key, '');
    else node.setAttribute(key, String(value));
  }
  append(node, children);
  return node;
}

/** Append children (nested arrays allowed; null/undefined skipped; primitives as text). */
export function append(node, children) {
  for (const child of children.flat(Infinity)) {
    if (child === null || child === undefined || child === false) continue;
    node.appendChild(child instanceof Node ? child : document.createTextNode(String(child)));
  }
  return node;
}

/** Remove all children of a node and append new ones. */
export function replace(node, ...children) {
  node.replaceChildren();
  return append(node, children);
}

/** document.getElementById that throws on a missing id (a page/markup mismatch is a bug). */
export function byId(id) {
  const node = document.getElementById(id);
  if (!node) throw new Error(`missing element #${id}`);
  return node;
}

/** A table with a header row; `columns` = [{label, num}], rows appended by the caller. */
export function table(columns, id) {
  const thead = el('thead', {}, el('tr', {}, columns.map((c) =>
    el('th', { class: c.num ? 'num' : null, title: c.title || null }, c.label))));
  const tbody = el('tbody');
  const t = el('table', { class: 'data', id }, thead, tbody);
  return { table: t, tbody, wrap: el('div', { class: 'table-wrap' }, t) };
}

/** A "no data" row spanning `ncols` columns. */
export function emptyRow(ncols, message) {
  return el('tr', {}, el('td', { class: 'empty', colspan: ncols }, message));
}
