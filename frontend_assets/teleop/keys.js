// Teleop by keyboard (and gamepad) for the studio's Teleop tab.
// viser forwards no key events to Python, so this script turns keys into clicks on the tab's own jog
// buttons: every command then takes the same path as a mouse click (viser's websocket, the session's
// command queue). It acts only while the Teleop tab is shown and no text field has the focus, and it
// takes its keys from viser's camera (which also listens to WASD / QE / arrows) only then.
(function () {
  if (window.__obeyedTeleopKeys) return;
  window.__obeyedTeleopKeys = true;
  const KEYS = {
    KeyW: "x+", ArrowUp: "x+", KeyS: "x-", ArrowDown: "x-",
    KeyA: "y+", ArrowLeft: "y+", KeyD: "y-", ArrowRight: "y-",
    KeyR: "z+", PageUp: "z+", KeyF: "z-", PageDown: "z-",
    KeyQ: "yaw+", KeyE: "yaw-",
    KeyC: "close", KeyO: "open", KeyH: "home", Enter: "End episode (save recording)",
    Digit1: "1 mm", Digit2: "5 mm", Digit3: "20 mm", Digit4: "50 mm",
    Digit7: "2 deg", Digit8: "10 deg", Digit9: "30 deg",
  };
  const REPEAT_MS = 120; // a held key jogs at most this often (the arm moves at 10 Hz)
  // viser sends GUI messages through one sender that passes at most one per 50 ms and, of the messages
  // handed to it within that window, sends only the latest: two clicks closer than that lose the first
  // (a burst of jog keys loses jogs, a step key followed at once by a jog loses the jog). So presses
  // are queued and clicked in order at least this far apart.
  const SEND_GAP_MS = 80;
  const pending = [];
  let draining = false;
  let last = 0;
  function button(label) {
    for (const b of document.querySelectorAll("button")) {
      if (b.offsetParent !== null && b.textContent.trim() === label) return b;
    }
    return null;
  }
  function teleopShown() { return button("home") !== null; }
  function typing(t) {
    return t instanceof HTMLElement && (t.isContentEditable || ["INPUT", "TEXTAREA", "SELECT"].includes(t.tagName));
  }
  function press(label, repeat) {
    if (button(label) === null) return false;
    if (repeat && pending.length > 0) return true; // a held key or stick: no backlog once it is let go
    pending.push(label);
    if (!draining) drain();
    return true;
  }
  function drain() {
    const label = pending.shift();
    if (label === undefined) { draining = false; return; }
    draining = true;
    const b = button(label);
    if (b) b.click();
    setTimeout(drain, SEND_GAP_MS); // timers of one page fire in deadline order: after viser's 50 ms one
  }
  function onKey(e) {
    const label = KEYS[e.code];
    if (!label || e.ctrlKey || e.metaKey || e.altKey || typing(e.target) || typing(document.activeElement)) return;
    if (!teleopShown()) return;
    e.preventDefault();
    e.stopImmediatePropagation(); // the camera's WASD / arrow movement stays still while jogging
    if (e.type !== "keydown") return;
    const now = performance.now();
    if (e.repeat && now - last < REPEAT_MS) return;
    last = now;
    press(label, e.repeat);
  }
  window.addEventListener("keydown", onKey, true);
  window.addEventListener("keyup", onKey, true);
  // Gamepad (browser Gamepad API): left stick x / y, right stick z, A close, B open, Y home, through the
  // same buttons. Polled (the API has no input events) only once a pad has connected: looking up the
  // buttons lays the page out, which a page without a pad should not pay for.
  const PAD = [[0, "y-", "y+"], [1, "x-", "x+"], [3, "z-", "z+"]];
  const PAD_BUTTONS = [[0, "close"], [1, "open"], [3, "home"]];
  const held = new Set();
  let polling = false;
  window.addEventListener("gamepadconnected", function () {
    if (!polling) { polling = true; setInterval(pollPads, REPEAT_MS); }
  });
  function pollPads() {
    if (!navigator.getGamepads || !teleopShown()) return;
    for (const pad of navigator.getGamepads()) {
      if (!pad) continue;
      for (const [axis, pos, neg] of PAD) {
        const v = pad.axes[axis] || 0;
        if (Math.abs(v) > 0.5) press(v > 0 ? pos : neg, true);
      }
      for (const [i, label] of PAD_BUTTONS) {
        const down = pad.buttons[i] && pad.buttons[i].pressed;
        const key = pad.index + ":" + i;
        if (down && !held.has(key)) press(label);
        if (down) held.add(key); else held.delete(key);
      }
    }
  }
})();
