// The page's side of the teleop heartbeat (hmc_app/teleop/heartbeat.py). The server asks
// each tab for one localStorage key through viser's local_storage API, five times a
// second; this script keeps that key's value current with what only the page knows:
//   {"frames": animation frames the tab has drawn since it loaded, "visible": tab shown}
// The server turns the frame count into the page's frame rate and shows it, with a
// hidden tab, in the status panel. It is called with one object:
//   key:           the localStorage key for this tab (one per viser client id: the
//                  storage is shared by every tab of the origin)
//   writePeriodMs: the least time between two writes [ms]
// Running it again (a tab that reconnects gets a new client id) moves the report to the
// new key and removes the old one; the frame counter and its loop carry on.
(config) => {
  const state = (window.hmcHeartbeat ??= { key: null, frames: 0, lastWrite: -Infinity });
  const write = () => {
    try {
      localStorage.setItem(
        state.key,
        JSON.stringify({ frames: state.frames, visible: document.visibilityState === "visible" }),
      );
    } catch (error) {
      // Storage blocked or full: the server's request still gets an answer, without a report.
    }
  };
  const forget = (key) => {
    try {
      localStorage.removeItem(key);
    } catch (error) {
      // Nothing was written either.
    }
  };
  if (state.key !== null && state.key !== config.key) {
    forget(state.key);
  }
  const firstRun = state.key === null;
  state.key = config.key;
  state.writePeriodMs = config.writePeriodMs;
  if (firstRun) {
    const frame = (now) => {
      state.frames += 1;
      if (now - state.lastWrite >= state.writePeriodMs) {
        state.lastWrite = now;
        write();
      }
      requestAnimationFrame(frame);
    };
    requestAnimationFrame(frame);
    document.addEventListener("visibilitychange", write);
    window.addEventListener("pagehide", () => forget(state.key));
  }
  write();
};
