import { useEffect, useRef } from "react";

export interface ReviewKeyHandlers {
  togglePlay: () => void;
  step: (delta: number) => void;
  /** Home (0) / End (the last step) */
  seek?: (where: "first" | "last") => void;
  /** [ : the range starts at the current step */
  setStartStep: () => void;
  /** ] : the range ends at the current step */
  setEndStep: () => void;
  addMark: () => void;
  removeMark: () => void;
  undo?: () => void;
  redo?: () => void;
  escape?: () => void;
}

const tagOf = (el: HTMLElement | null) => el?.tagName?.toLowerCase() ?? "";

/** A field that takes typed text (its own space, arrows, Home/End, brackets and Ctrl+Z). */
function typingIn(el: HTMLElement | null): boolean {
  if (!el || !el.tagName) return false;
  const tag = tagOf(el);
  if (tag === "textarea" || tag === "select" || el.isContentEditable) return true;
  if (tag === "input") {
    const type = (el as HTMLInputElement).type;
    return !["range", "checkbox", "radio", "button", "submit"].includes(type);
  }
  return false;
}

/**
 * Review shortcuts, whatever has focus: space play/pause, ←/→ step (Shift: 5), Home/End first/last
 * step, [ and ] range start/end, Enter add (or update) the mark, Delete/Backspace remove the selected
 * mark, Ctrl+Z / Ctrl+Shift+Z (Ctrl+Y) undo/redo a mark change, Esc clear.
 * In a text field only Enter (adds the mark: a single-line field has nothing else to do with it) and
 * Esc (leaves the field) are taken; everything else types. Space and Enter on an ordinary button
 * click it; on the trajectory and mark buttons (data-review-keys) Enter adds the mark instead of
 * choosing the same one again. Radios and the scrubber keep their arrows; checkboxes their space.
 */
export function useReviewKeys(h: ReviewKeyHandlers, enabled = true) {
  const ref = useRef(h);
  ref.current = h;
  useEffect(() => {
    if (!enabled) return;
    const on = (e: KeyboardEvent) => {
      if (e.defaultPrevented || e.isComposing) return;
      const el = e.target as HTMLElement | null;
      const tag = tagOf(el);
      const typing = typingIn(el);
      const k = e.key;
      if (e.ctrlKey || e.metaKey) {
        if (typing || e.altKey) return; // the field's own undo
        const lower = k.toLowerCase();
        if (lower === "z") {
          e.preventDefault();
          (e.shiftKey ? ref.current.redo : ref.current.undo)?.();
        } else if (lower === "y") {
          e.preventDefault();
          ref.current.redo?.();
        }
        return;
      }
      if (e.altKey) return;
      if (typing) {
        if (k === "Enter" && tag === "input") {
          e.preventDefault();
          ref.current.addMark();
        } else if (k === "Escape") el?.blur();
        return;
      }
      const onButton = tag === "button" || tag === "a" || tag === "summary";
      const reviewButton = onButton && el?.dataset.reviewKeys === "true";
      const type = tag === "input" ? (el as HTMLInputElement).type : "";
      if ((type === "checkbox" || type === "radio") && (k === " " || k === "Spacebar")) return;
      if ((type === "radio" || type === "range") && ["ArrowLeft", "ArrowRight", "ArrowUp", "ArrowDown", "Home", "End"].includes(k)) return;
      switch (k) {
        case " ":
        case "Spacebar":
          if (onButton && !reviewButton) return; // let buttons click
          e.preventDefault();
          ref.current.togglePlay();
          break;
        case "ArrowLeft":
          e.preventDefault();
          ref.current.step(e.shiftKey ? -5 : -1);
          break;
        case "ArrowRight":
          e.preventDefault();
          ref.current.step(e.shiftKey ? 5 : 1);
          break;
        case "Home":
          e.preventDefault();
          ref.current.seek?.("first");
          break;
        case "End":
          e.preventDefault();
          ref.current.seek?.("last");
          break;
        case "[":
          e.preventDefault();
          ref.current.setStartStep();
          break;
        case "]":
          e.preventDefault();
          ref.current.setEndStep();
          break;
        case "Enter":
          if (onButton && !reviewButton) return;
          e.preventDefault();
          ref.current.addMark();
          break;
        case "Delete":
        case "Backspace":
          e.preventDefault();
          ref.current.removeMark();
          break;
        case "Escape":
          ref.current.escape?.();
          break;
      }
    };
    window.addEventListener("keydown", on);
    return () => window.removeEventListener("keydown", on);
  }, [enabled]);
}
