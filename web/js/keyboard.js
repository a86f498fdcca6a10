// Keyboard shortcuts: Space plays or pauses, S or → steps, N starts a new episode, F forks or
// unforks. They are off while typing in a field; sliders keep the arrows and checkboxes the space
// bar, and a held key repeats at most every 150 ms.
//
//   installKeyboard({ togglePlay, step, newEpisode, toggleFork });

/** Least time between two repeats of a held key (ms). */
const REPEAT_MS = 150;

export function installKeyboard({ togglePlay, step, newEpisode, toggleFork }) {
  const actions = {
    ' ': togglePlay,
    s: step,
    S: step,
    ArrowRight: step,
    n: newEpisode,
    N: newEpisode,
    f: toggleFork,
    F: toggleFork,
  };
  let lastRepeat = 0;
  document.addEventListener('keydown', (e) => {
    if (e.ctrlKey || e.metaKey || e.altKey) return;
    const t = e.target;
    if (t && (t.tagName === 'SELECT' || t.tagName === 'TEXTAREA' || t.isContentEditable)) return;
    if (t && t.tagName === 'INPUT') {
      // Typing fields keep every key; sliders keep the arrows, checkboxes the space bar.
      if (t.type === 'range' && /^(Arrow|Home|End|Page)/.test(e.key)) return;
      if (t.type === 'checkbox' && e.key === ' ') return;
      if (t.type !== 'range' && t.type !== 'checkbox') return;
    }
    if (e.repeat) {
      const now = performance.now();
      if (now - lastRepeat < REPEAT_MS) {
        e.preventDefault();
        return;
      }
      lastRepeat = now;
    }
    const action = Object.hasOwn(actions, e.key) ? actions[e.key] : null;
    if (!action) return;
    e.preventDefault();
    action();
  });
  // A focused button would also "click" on Space: the shortcut has handled it.
  document.addEventListener('keyup', (e) => {
    if (e.key === ' ' && e.target && e.target.tagName === 'BUTTON') e.preventDefault();
  });
}
