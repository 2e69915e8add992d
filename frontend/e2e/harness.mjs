// What an e2e script in real headless Chromium needs: the browser (playwright-core + Debian's chromium),
// checks that are counted and printed, the REST API, screenshots in e2e/screenshots/, and the summary
// line "e2e: N passed, M failed" with a non-zero exit on a failure.
import { chromium } from "playwright-core";
import { existsSync, mkdirSync, mkdtempSync, rmSync } from "node:fs";
import { tmpdir } from "node:os";
import { dirname, join } from "node:path";
import { fileURLToPath } from "node:url";

const here = dirname(fileURLToPath(import.meta.url));
export const BASE = (process.env.ITERS_E2E_URL || "http://127.0.0.1:8000").replace(/\/$/, "");
export const TIMEOUT = Number(process.env.ITERS_E2E_TIMEOUT_MS || 240_000);
const CHROMIUM = process.env.CHROMIUM_PATH || process.env.PLAYWRIGHT_CHROMIUM_EXECUTABLE_PATH ||
  ["/usr/bin/chromium", "/usr/bin/chromium-browser"].find((p) => existsSync(p)) || "/usr/bin/chromium";
const SHOTS = join(here, "screenshots");

/** Headless Chromium in a throw-away profile: its page, the errors the page logged, and `close()`. */
export async function launch() {
  const profile = mkdtempSync(join(tmpdir(), "iters-e2e-profile-"));
  const browser = await chromium.launchPersistentContext(profile, {
    executablePath: CHROMIUM,
    headless: true,
    args: ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
      "--disable-sync", "--no-first-run", "--disable-dev-shm-usage"],
    viewport: { width: 1440, height: 960 },
  });
  const page = browser.pages()[0] ?? (await browser.newPage());
  const consoleErrors = [];
  page.on("console", (m) => m.type() === "error" && consoleErrors.push(m.text()));
  page.on("pageerror", (e) => consoleErrors.push(String(e)));
  const close = async () => {
    await browser.close();
    rmSync(profile, { recursive: true, force: true });
  };
  return { page, consoleErrors, close };
}

/** `launch()` plus counted checks, screenshots, a log with the time and `finish()` (summary; failures). */
export async function openBrowser(name) {
  mkdirSync(SHOTS, { recursive: true });
  const results = [];
  const t0 = Date.now();
  const log = (...a) => console.log(`[${name} +${((Date.now() - t0) / 1000).toFixed(1)}s]`, ...a);
  const { page, consoleErrors, close } = await launch();
  const check = (what, ok, detail = "") => {
    results.push({ what, ok: !!ok });
    log(`${ok ? "PASS" : "FAIL"} ${what}${detail ? ` — ${detail}` : ""}`);
    return !!ok;
  };
  const shot = async (file) => {
    await page.screenshot({ path: join(SHOTS, `${file}.png`), fullPage: true });
    log(`screenshot ${file}.png`);
  };
  const finish = async () => {
    await close();
    const passed = results.filter((r) => r.ok).length;
    console.log(`\n${name}: ${passed} passed, ${results.length - passed} failed`);
    return results.length - passed;
  };
  return { page, check, shot, log, consoleErrors, finish };
}

export async function api(path, init) {
  const res = await fetch(BASE + "/api/v1" + path, init);
  const type = res.headers.get("content-type") || "";
  const body = type.includes("json") ? await res.json().catch(() => null) : await res.text();
  if (!res.ok) throw new Error(`${init?.method ?? "GET"} ${path}: HTTP ${res.status} ${JSON.stringify(body)}`);
  return body;
}

export const post = (path, body) =>
  api(path, { method: "POST", headers: { "content-type": "application/json" }, body: body === undefined ? undefined : JSON.stringify(body) });

/** Poll `fn` every `everyMs` until it returns a truthy value (returned) or `ms` pass (then null). */
export async function until(fn, ms = TIMEOUT, everyMs = 250) {
  const end = Date.now() + ms;
  while (Date.now() < end) {
    const v = await fn();
    if (v) return v;
    await new Promise((r) => setTimeout(r, everyMs));
  }
  return null;
}
