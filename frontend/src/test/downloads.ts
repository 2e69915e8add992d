// Test helper for downloads saved from a Blob (lib/download.ts): jsdom has no object URLs, and clicking the
// hidden link would try to navigate, so the click is recorded instead.
import { vi } from "vitest";

/** Stub object URLs and the link click; returns the list each saved file is pushed to ({href, download}). */
export function recordDownloads(url = "blob:http://localhost/file"): { href: string; download: string }[] {
  const saved: { href: string; download: string }[] = [];
  Object.assign(URL, { createObjectURL: vi.fn(() => url), revokeObjectURL: vi.fn() });
  vi.spyOn(HTMLAnchorElement.prototype, "click").mockImplementation(function (this: HTMLAnchorElement) {
    saved.push({ href: this.href, download: this.download });
  });
  return saved;
}
