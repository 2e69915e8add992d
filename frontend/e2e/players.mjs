// Screenshots of the environment players (no assertions beyond "it rendered"): the Highway player
// from a trajectory recorded with the real highway env (e2e/fixtures-highway.json; API answers mocked
// with page.route, since a real Highway run takes minutes), and the Inventory player from a real run
// when ITERS_E2E_INVENTORY_RUN=<id> is given. `ITERS_E2E_URL=... node e2e/players.mjs`
import { chromium } from "playwright-core";
import { mkdtempSync, readFileSync, rmSync } from "node:fs";
import { tmpdir } from "node:os";
import { dirname, join } from "node:path";
import { fileURLToPath } from "node:url";

const here = dirname(fileURLToPath(import.meta.url));
const BASE = (process.env.ITERS_E2E_URL || "http://127.0.0.1:8000").replace(/\/$/, "");
const fx = JSON.parse(readFileSync(join(here, "fixtures-highway.json"), "utf8"));
const profile = mkdtempSync(join(tmpdir(), "iters-e2e-profile-"));
const ctx = await chromium.launchPersistentContext(profile, {
  executablePath: process.env.CHROMIUM_PATH || "/usr/bin/chromium",
  headless: true,
  args: ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run"],
  viewport: { width: 1440, height: 960 },
});
const page = ctx.pages()[0] ?? (await ctx.newPage());
let ok = 0;
try {
  const now = new Date().toISOString();
  const run = { id: 999, name: "highway (recorded)", env: "highway", env_kwargs: {}, k: 10000, n: 50, m: 1, l: 5, p: 10000, lmbda: 2, dqn: {}, seed: 0, auto: false, evaluate_baselines: false, status: "awaiting_feedback", current_iteration: 2, error: null, created_at: now, updated_at: now };
  const it = (index, status) => ({ index, status, progress: 1, steps_done: 10000, metrics: {}, timings: {}, n_marks: 0, attempts: 1, last_error: null, submitted_at: null, created_at: now, updated_at: now });
  await page.route("**/api/v1/**", async (route) => {
    const u = new URL(route.request().url());
    const p = u.pathname.replace("/api/v1", "");
    const json = (b) => route.fulfill({ status: 200, contentType: "application/json", body: JSON.stringify(b) });
    if (p === "/envs") return json([fx.env]);
    if (p === "/runs/999") return json(run);
    if (p === "/runs/999/iterations/1") return json(it(1, "done"));
    if (p === "/runs/999/iterations/1/trajectories") return json({ items: [fx.trajectory], total: 1, version: 1 });
    if (p === "/runs/999/iterations/1/marks") return json({ items: [], total: 0 });
    return route.fulfill({ status: 404, contentType: "application/json", body: JSON.stringify({ detail: "not in the fixture", code: "not_found" }) });
  });
  await page.goto(`${BASE}/#/runs/999/iterations/1`);
  await page.waitForSelector('[data-testid="highway-view"]');
  for (let i = 0; i < 6; i++) await page.keyboard.press("ArrowRight");
  await page.screenshot({ path: join(here, "screenshots", "20-player-highway.png"), fullPage: true });
  console.log("highway player rendered; shaping strip:", await page.getByTestId("shaping-strip").count());
  ok++;
  await page.unrouteAll();
  const inv = process.env.ITERS_E2E_INVENTORY_RUN;
  if (inv) {
    await page.goto("about:blank");
    await page.goto(`${BASE}/#/runs/${inv}/iterations/1`);
    await page.waitForSelector('[data-testid="inventory-view"] .recharts-wrapper');
    for (let i = 0; i < 5; i++) await page.keyboard.press("ArrowRight");
    await page.waitForTimeout(300);
    await page.screenshot({ path: join(here, "screenshots", "21-player-inventory.png"), fullPage: true });
    console.log("inventory player rendered");
    ok++;
  }
} finally {
  await ctx.close();
  rmSync(profile, { recursive: true, force: true });
}
console.log(`players: ${ok} passed, 0 failed`);
