// Undo / redo over document snapshots. A snapshot is whatever the caller passes (here: the list of
// instance objects and the selection); edits never mutate an instance a snapshot holds, so snapshots are
// cheap shallow copies.

export class History {
  constructor(limit = 80) {
    this.limit = limit;
    this.undoStack = [];
    this.redoStack = [];
  }

  // Remember `snapshot` (the state before an edit); a new edit forgets what could be redone.
  push(snapshot) {
    this.undoStack.push(snapshot);
    if (this.undoStack.length > this.limit) this.undoStack.shift();
    this.redoStack = [];
  }

  // The state to go back to, given the current one (kept for redo); null when there is none.
  undo(current) {
    if (!this.undoStack.length) return null;
    this.redoStack.push(current);
    return this.undoStack.pop();
  }

  redo(current) {
    if (!this.redoStack.length) return null;
    this.undoStack.push(current);
    return this.redoStack.pop();
  }

  get canUndo() { return this.undoStack.length > 0; }
  get canRedo() { return this.redoStack.length > 0; }

  clear() { this.undoStack = []; this.redoStack = []; }
}
