import { useEffect, useRef } from "react";

export interface ReviewKeyHandlers {
  togglePlay: () => void;
  step: (delta: number) => void;
  setStart: () => void;
  setEnd: () => void;
  addMark: () => void;
  removeMark: () => void;
  escape?: () => void;
}

function typingIn(target: EventTarget | null): boolean {
  const el = target as HTMLElement | null;
  if (!el || !el.tagName) return false;
  const tag = el.tagName.toLowerCase();
  if (tag === "textarea" || tag === "select" || el.isContentEditable) return true;
  if (tag === "input") {
    const type = (el as HTMLInputElement).type;
    return !["range", "checkbox", "radio", "button", "submit"].includes(type);
  }
  return false;
}

/**
 * Review shortcuts: space play/pause, ←/→ step (shift: 5), [ and ] range start/end,
 * Enter add the mark, Delete/Backspace remove the selected mark. Ignored while typing in a field.
 */
export function useReviewKeys(h: ReviewKeyHandlers, enabled = true) {
  const ref = useRef(h);
  ref.current = h;
  useEffect(() => {
    if (!enabled) return;
    const on = (e: KeyboardEvent) => {
      if (e.altKey || e.ctrlKey || e.metaKey) return;
      if (typingIn(e.target)) {
        if (e.key === "Escape") (e.target as HTMLElement).blur();
        return;
      }
      const el = e.target as HTMLElement | null;
      const tag = el?.tagName?.toLowerCase();
      const onButton = tag === "button" || tag === "a";
      // checkboxes, radios and the scrubber keep their own space / arrow behaviour
      const nativeKeys = tag === "input" && ["checkbox", "radio", "range"].includes((el as HTMLInputElement).type);
      if (nativeKeys && [" ", "Spacebar", "ArrowLeft", "ArrowRight"].includes(e.key)) return;
      switch (e.key) {
        case " ":
        case "Spacebar":
          if (onButton) return; // let buttons click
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
        case "[":
          e.preventDefault();
          ref.current.setStart();
          break;
        case "]":
          e.preventDefault();
          ref.current.setEnd();
          break;
        case "Enter":
          if (onButton) return;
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
