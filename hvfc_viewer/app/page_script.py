"""The page's own script and style, run in its `<head>` before viser's client (injected by
software_gl.client_root beside HEAD_JS): keys, the layout on any screen, viser's notice.

viser 1.1.1 sends no key events to the server, so the keys are the page's: a key presses
the button its labels name (labels.KEY_BUTTONS: Space pause/resume, R reset, C camera
view / 3D view, H help; Esc closes viser's modal by itself), the visible enabled one, as a
click would, so that the server's refusals and toggles hold for keys too. Keys do nothing
while the user types in a text field or holds a modifier.

viser's keyboard camera (W A S D Q E and the arrows, on `document`) also took the arrows
of a focused slider or button: here a key on a focused control stops at `<body>`, after
the control has handled it and before viser's camera sees it.

Layout: below PHONE_WIDTH_PX (viser's own mobile breakpoint, Mantine's `xs`) viser shows
its panel as a bottom sheet; the page folds it once at load (its handle is the drawer's
tab) and opens the camera view, whose picture fills the screen. Wider, the panel is
viser's docked column, which folds to a strip by its own button. Buttons wrap their label
rather than cut it. viser's "Software WebGL rendering detected" notice never closes by
itself and repeats the page's own one-line note: the page closes it.

The status stays pinned at the panel's top while the panel scrolls (a tall tab, the
plots): its block is `position: sticky`, and the panel's inner wrappers that clip without
scrolling clip as `overflow: clip`, which, unlike `hidden`, leaves the panel's own scroll
area the one sticky follows. On a phone the folded drawer hides the status: a bar at the
screen's top copies it, with a help button. What the script did is left in
`window.__hvfcPage` ({keys, folded, cameraView, noticeClosed, pinned}) for the tests
(tests/test_page_layout.py).
"""

from __future__ import annotations

import json

from .labels import CAMERA_VIEW_LABEL, CLOSE_HELP_LABEL, HELP_LABEL, KEY_BUTTONS

STATUS_TEXT = "pixel error"  # the pinned status starts so (status.py): the phone's bar copies it
PHONE_WIDTH_PX = 576  # [CSS px] viser's mobile breakpoint (36em): the panel a bottom sheet
VISER_SOFTWARE_NOTICE = "Software WebGL rendering detected"
# viser's keyboard camera controls (CameraControls.tsx), by KeyboardEvent.code
CAMERA_KEYS = ("KeyW", "KeyA", "KeyS", "KeyD", "KeyQ", "KeyE",
               "ArrowUp", "ArrowDown", "ArrowLeft", "ArrowRight")

PAGE_CSS = """
/* a button's label wraps rather than being cut (Mantine buttons are one line, 36 px) */
.mantine-Button-root { height: auto; min-height: 2.25rem; padding-top: 0.25rem;
  padding-bottom: 0.25rem; }
.mantine-Button-label, .mantine-Button-inner { white-space: normal; overflow: visible;
  height: auto; text-align: center; line-height: 1.2; }
"""

# Esc presses the help's own close button (viser's modals close only from the server)
PAGE_KEYS = KEY_BUTTONS | {"Escape": (CLOSE_HELP_LABEL,)}
_CONFIG = {"keys": {k: list(v) for k, v in PAGE_KEYS.items()}, "help": HELP_LABEL,
           "status": STATUS_TEXT,
           "cameraKeys": list(CAMERA_KEYS), "phonePx": PHONE_WIDTH_PX,
           "cameraView": CAMERA_VIEW_LABEL, "notice": VISER_SOFTWARE_NOTICE}

PAGE_JS = """(() => {
  const CFG = %(cfg)s;
  const S = window.__hvfcPage = {keys: 0, lastKey: null, folded: false, cameraView: false,
                                 noticeClosed: false, pinned: false};
  const typing = (el) => !!el && (el.isContentEditable || el.tagName === 'TEXTAREA'
    || (el.tagName === 'INPUT' && !['checkbox', 'radio', 'button', 'range']
        .includes((el.type || '').toLowerCase()))
    || el.tagName === 'SELECT');
  const label = (b) => (b.textContent || '').trim();
  const shown = (el) => el.offsetParent !== null || getComputedStyle(el).position === 'fixed';
  // the enabled button with one of `labels` as its text, a visible one first
  const button = (labels) => {
    const all = [...document.querySelectorAll('button')].filter((b) =>
      labels.includes(label(b)) && !b.disabled && b.getAttribute('data-disabled') === null);
    return all.find(shown) || all[0] || null;
  };
  S.press = (key) => {
    const labels = CFG.keys[key];
    const b = labels && button(labels);
    if (!b) return false;
    b.click();
    S.keys += 1;
    S.lastKey = key;
    return true;
  };
  let swallowUp = null;  // a Space that pressed a button: its keyup must not click again
  document.addEventListener('keydown', (e) => {
    if (e.defaultPrevented || e.ctrlKey || e.metaKey || e.altKey || e.repeat) return;
    if (typing(e.target)) return;
    const key = e.key.length === 1 ? e.key.toLowerCase() : e.key;
    if (!(key in CFG.keys)) return;
    if (S.press(key)) { e.preventDefault(); swallowUp = e.code; }
  }, true);
  document.addEventListener('keyup', (e) => {
    if (swallowUp !== null && e.code === swallowUp) { e.preventDefault(); swallowUp = null; }
  }, true);
  // a focused control keeps its keys: viser's keyboard camera (on document) never sees them
  const guard = (e) => {
    const t = e.target;
    if (!CFG.cameraKeys.includes(e.code) || !t || t === document.body
        || t === document.documentElement || t.tagName === 'CANVAS') return;
    e.stopPropagation();
  };
  const style = document.createElement('style');
  style.dataset.hvfc = 'page';
  style.textContent = CFG.css;
  document.head.appendChild(style);
  const phone = () => window.matchMedia('(max-width: ' + CFG.phonePx + 'px)').matches;
  const tidy = () => {
    if (!document.body) return false;
    if (!document.body.__hvfcGuard) {
      document.body.addEventListener('keydown', guard);
      document.body.addEventListener('keyup', guard);
      document.body.__hvfcGuard = true;
    }
    for (const n of document.querySelectorAll('.mantine-Notification-root')) {
      if (!(n.textContent || '').includes(CFG.notice)) continue;
      const close = n.querySelector('button');
      if (close) { close.click(); S.noticeClosed = true; }
    }
    if (!phone()) return S.noticeClosed;
    if (!S.folded) {  // viser's bottom sheet: its handle holds the connection status
      const handle = [...document.querySelectorAll('div')].find((d) =>
        d.style.cursor === 'pointer' && d.style.height === '3.5em');
      const contents = handle && handle.parentElement
        && handle.parentElement.querySelector('.mantine-Collapse-root, [data-collapse]');
      if (handle && button([CFG.cameraView])) { handle.click(); S.folded = true; }
      else if (handle && contents && contents.offsetHeight === 0) S.folded = true;
    }
    if (!S.cameraView) {
      const b = button([CFG.cameraView]);
      if (b) { b.click(); S.cameraView = true; }
    }
    return S.folded && S.cameraView && S.noticeClosed;
  };
  let tries = 0;
  const timer = setInterval(() => { if (tidy() || ++tries > 240) clearInterval(timer); }, 250);
  // A phone's folded drawer hides the status: a bar at the screen's top copies it, with
  // the help button (it presses the panel's)
  const bar = () => {
    let el = document.getElementById('hvfc-phone-bar');
    if (!phone()) { if (el) el.remove(); return; }
    if (!document.body) return;
    const status = [...document.querySelectorAll('p')].find((d) =>
      (d.textContent || '').trim().startsWith(CFG.status));
    if (!el) {
      el = document.createElement('div');
      el.id = 'hvfc-phone-bar';
      Object.assign(el.style, {position: 'fixed', left: '0', top: '0', right: '0',
        zIndex: '20', background: 'rgba(255,255,255,0.92)', font: '12px sans-serif',
        padding: '4px 6px', display: 'flex', gap: '6px', alignItems: 'flex-start'});
      const text = document.createElement('div');
      text.style.flex = '1';
      const help = document.createElement('button');
      help.textContent = '?';
      help.title = CFG.help;
      help.setAttribute('aria-label', CFG.help);
      Object.assign(help.style, {width: '28px', height: '28px', borderRadius: '14px',
        border: 'none', background: '#228be6', color: '#fff', fontWeight: 'bold'});
      help.addEventListener('click', () => { const b = button([CFG.help]); if (b) b.click(); });
      el.append(text, help);
      document.body.appendChild(el);
    }
    if (status && el.firstChild.innerHTML !== status.innerHTML) {
      el.firstChild.innerHTML = status.innerHTML;
    }
  };
  setInterval(bar, 500);
  // The status pinned at the top of the panel's scroll area (the module docstring)
  const pin = () => {
    if (phone()) return;
    const status = [...document.querySelectorAll('p')].find((d) =>
      (d.textContent || '').trim().startsWith(CFG.status));
    const block = status && status.parentElement;
    if (!block || block.__hvfcPinned) return;
    Object.assign(block.style, {position: 'sticky', top: '0', zIndex: '3',
      background: 'var(--mantine-color-body, #fff)'});
    for (let e = block.parentElement; e; e = e.parentElement) {
      if (e.classList.contains('mantine-ScrollArea-viewport')) break;
      if (getComputedStyle(e).overflowY === 'hidden') e.style.overflow = 'clip';
    }
    block.__hvfcPinned = true;
    S.pinned = true;
  };
  setInterval(pin, 500);
})();"""


def page_js() -> str:
    """The page script (module docstring), configured: the keys' labels, the style."""
    return PAGE_JS % {"cfg": json.dumps(_CONFIG | {"css": PAGE_CSS})}
