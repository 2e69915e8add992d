import { useCallback, useEffect, useState } from "react";
import { clampStep } from "./range";

export const SPEEDS = [0.5, 1, 2, 4] as const;

export interface Playback {
  current: number;
  playing: boolean;
  speed: number;
  setSpeed: (s: number) => void;
  /** go to a step (of a trajectory `within` steps long, when it is not the current one yet) */
  seek: (step: number, within?: number) => void;
  /** move by delta steps from wherever playback is (functional: fast key repeat) */
  step: (delta: number) => void;
  toggle: () => void;
  pause: () => void;
  /** back to step 0, paused (a new trajectory) */
  reset: () => void;
}

/** Current step and play/pause of one trajectory of `length` steps; playback stops at the last step. */
export function useTrajectoryPlayback(length: number, intervalMs = 350): Playback {
  const [current, setCurrent] = useState(0);
  const [playing, setPlaying] = useState(false);
  const [speed, setSpeed] = useState(1);

  useEffect(() => {
    if (!playing) return;
    const t = setInterval(() => {
      setCurrent((c) => {
        if (c >= length - 1) {
          setPlaying(false);
          return c;
        }
        return c + 1;
      });
    }, intervalMs / speed);
    return () => clearInterval(t);
  }, [playing, length, intervalMs, speed]);

  // a shorter trajectory: keep the step inside it
  useEffect(() => {
    setCurrent((c) => (length ? clampStep(c, length) : 0));
  }, [length]);

  const seek = useCallback((s: number, within?: number) => {
    setPlaying(false);
    const n = within ?? length;
    setCurrent(n ? clampStep(s, n) : 0);
  }, [length]);
  const step = useCallback((delta: number) => {
    setPlaying(false);
    setCurrent((c) => (length ? clampStep(c + delta, length) : 0));
  }, [length]);
  const toggle = useCallback(() => {
    setPlaying((p) => (length ? !p : false));
    // at the end, play starts over
    setCurrent((c) => (length && c >= length - 1 ? 0 : c));
  }, [length]);
  const pause = useCallback(() => setPlaying(false), []);
  const reset = useCallback(() => {
    setPlaying(false);
    setCurrent(0);
  }, []);
  return { current, playing, speed, setSpeed, seek, step, toggle, pause, reset };
}
