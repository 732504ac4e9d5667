// Requests to the capd that served this page: JSON in and out, the token when the page was given one.
const params = new URLSearchParams(location.search);
if (params.get('token')) sessionStorage.setItem('capd-token', params.get('token'));

export function token() { return sessionStorage.getItem('capd-token') || ''; }

function headers(extra) {
  const h = { ...extra };
  if (token()) h.Authorization = `Bearer ${token()}`;
  return h;
}

// A listener beyond localhost wants its token: asked once, kept for this tab.
function askToken(response) {
  if (response.status !== 401) return false;
  const given = prompt('This capd needs its API token:');
  if (!given) return false;
  sessionStorage.setItem('capd-token', given);
  return true;
}

export async function get(path) {
  let response = await fetch(path, { headers: headers({}) });
  if (askToken(response)) response = await fetch(path, { headers: headers({}) });
  return response.json();
}

export async function post(path, body) {
  const send = () => fetch(path, {
    method: 'POST', headers: headers({ 'Content-Type': 'application/json' }), body: JSON.stringify(body || {}),
  });
  let response = await send();
  if (askToken(response)) response = await send();
  return response.json();
}

export function liveUrl() {
  const query = token() ? `?token=${encodeURIComponent(token())}` : '';
  return `ws://${location.host}/live${query}`;
}

// A base64 string of little-endian values as a typed array.
export function decode(text, Type) {
  const bytes = Uint8Array.from(atob(text), (c) => c.charCodeAt(0));
  return new Type(bytes.buffer);
}

// An element with text (never markup: names come from files and users).
export function element(tag, text, className) {
  const node = document.createElement(tag);
  if (text !== undefined && text !== null) node.textContent = String(text);
  if (className) node.className = className;
  return node;
}
