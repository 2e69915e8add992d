// End-to-end test in real headless Chromium (playwright-core + Debian's chromium) against a running
// backend + worker: `ITERS_E2E_URL=http://127.0.0.1:8000 npm run e2e`
// (`make test-e2e` starts a throw-away API + worker and sets ITERS_E2E_URL).
//
// Starts a GridWorld run with a tiny k, waits for the review, marks one range by keyboard (feature
// explanation) and one by dragging (rule explanation, after seeing a rule error), submits, sees the
// next iteration begin, then reads the marks back through the API and checks ranges and explanations.
// Screenshots go to e2e/screenshots/. Prints "N passed, M failed" and exits non-zero on a failure.
import { chromium } from "playwright-core";
import { mkdirSync, mkdtempSync, rmSync, existsSync } from "node:fs";
import { tmpdir } from "node:os";
import { join, dirname } from "node:path";
import { fileURLToPath } from "node:url";

const here = dirname(fileURLToPath(import.meta.url));
const BASE = (process.env.ITERS_E2E_URL || "http://127.0.0.1:8000").replace(/\/$/, "");
const CHROMIUM = process.env.CHROMIUM_PATH || process.env.PLAYWRIGHT_CHROMIUM_EXECUTABLE_PATH ||
  ["/usr/bin/chromium", "/usr/bin/chromium-browser"].find((p) => existsSync(p)) || "/usr/bin/chromium";
const K = Number(process.env.ITERS_E2E_K || 300);
const TIMEOUT = Number(process.env.ITERS_E2E_TIMEOUT_MS || 240_000);
const SHOTS = join(here, "screenshots");
mkdirSync(SHOTS, { recursive: true });

const results = [];
const t0 = Date.now();
const log = (...a) => console.log(`[e2e +${((Date.now() - t0) / 1000).toFixed(1)}s]`, ...a);
function check(name, ok, detail = "") {
  results.push({ name, ok });
  log(`${ok ? "PASS" : "FAIL"} ${name}${detail ? ` — ${detail}` : ""}`);
  return ok;
}
async function api(path, init) {
  const res = await fetch(BASE + "/api/v1" + path, init);
  const body = await res.json().catch(() => null);
  if (!res.ok) throw new Error(`${init?.method ?? "GET"} ${path}: HTTP ${res.status} ${JSON.stringify(body)}`);
  return body;
}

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
const shot = async (name) => {
  await page.screenshot({ path: join(SHOTS, `${name}.png`), fullPage: true });
  log(`screenshot ${name}.png`);
};

let failed = false;
try {
  log(`app ${BASE}/ with ${CHROMIUM}`);
  // ---- new run -----------------------------------------------------------------------------------
  await page.goto(`${BASE}/#/new`);
  await page.getByRole("radio", { name: /GridWorld/ }).check({ force: true });
  const l = Number(await page.locator('input[name="l"]').inputValue());
  check("new-run form shows the GridWorld defaults from GET /envs", (await page.locator('input[name="k"]').inputValue()) === "20000" && l === 5,
    `k=${await page.locator('input[name="k"]').inputValue()} l=${l}`);
  // client-side validation: a bad value is stopped before anything is sent
  await page.locator('input[name="k"]').fill("0");
  await page.getByRole("button", { name: "Start run" }).click();
  check("invalid k is rejected in the form", await page.getByText("At least 1.").isVisible());
  await page.locator('input[name="k"]').fill(String(K));
  await page.locator('input[name="n"]').fill("3");
  await page.locator('input[name="m"]').fill("3");
  await page.locator('input[name="p"]').fill("200");
  await page.locator('input[name="seed"]').fill("3");
  await page.getByRole("textbox", { name: /Name/ }).fill("e2e gridworld");
  await shot("01-new-run");
  await page.getByRole("button", { name: "Start run" }).click();
  await page.waitForURL(/#\/runs\/\d+$/, { timeout: 20_000 });
  const runId = Number(page.url().match(/#\/runs\/(\d+)$/)[1]);
  log(`run ${runId} created`);
  const run = await api(`/runs/${runId}`);
  check("run created with the form's parameters", run.env === "gridworld" && run.k === K && run.n === 3 && run.m === 3 && run.l === 5 && run.seed === 3,
    JSON.stringify({ k: run.k, n: run.n, m: run.m, l: run.l, seed: run.seed }));

  // ---- dashboard: live status until the review is ready ----------------------------------------
  await page.waitForSelector(".iter-node", { timeout: TIMEOUT });
  await shot("02-dashboard-training");
  const review = page.getByTestId("review-link").first();
  await review.waitFor({ timeout: TIMEOUT });
  check("dashboard offers the review of iteration 1", (await review.textContent()).includes("Review iteration 1"));
  await shot("03-dashboard-awaiting-feedback");
  await review.click();
  await page.waitForSelector('[data-testid="player"]');
  await page.waitForSelector('[data-testid="gridworld-view"]');
  check("review shows the GridWorld player", true);
  const trajCount = await page.locator('[data-testid^="traj-"]').count();
  check("review lists the m ranked trajectories", trajCount === 3, `${trajCount} trajectories`);
  const trajs = (await api(`/runs/${runId}/iterations/1/trajectories`)).items.sort((a, b) => a.rank - b.rank);

  // ---- mark 1: keyboard, feature explanation --------------------------------------------------
  await page.getByTestId("traj-0").click();
  await page.getByLabel("A feature").check({ force: true });
  await page.getByRole("checkbox", { name: "orient" }).check();
  await page.locator("body").click({ position: { x: 5, y: 300 } }); // focus out of the form
  await page.keyboard.press(" ");
  await page.waitForTimeout(800);
  await page.keyboard.press(" ");
  // go to step 2 from wherever playback stopped
  const stepNow = Number((await page.getByTestId("step-counter").textContent()).match(/step (\d+)/)[1]);
  check("space plays the trajectory", stepNow > 0, `at step ${stepNow}`);
  for (let i = 0; i < stepNow; i++) await page.keyboard.press("ArrowLeft");
  await page.keyboard.press("ArrowRight");
  await page.keyboard.press("ArrowRight");
  await page.keyboard.press("[");
  for (let i = 0; i < 9; i++) await page.keyboard.press("ArrowRight"); // step 11: too long for l
  await page.keyboard.press("]");
  const kbLabel = await page.getByTestId("selection-label").textContent();
  check("keyboard [ ] selects a range of at most l steps", kbLabel.includes(`Range 7–11 · 5 of at most ${l}`), kbLabel);
  for (let i = 0; i < 2; i++) await page.keyboard.press("ArrowLeft");
  await page.keyboard.press("]"); // end at 9 → 7–9
  await shot("04-review-keyboard-range");
  await page.keyboard.press("Enter");
  await page.getByTestId("marks").getByText("steps 7–9").waitFor({ timeout: 15_000 });
  check("Enter adds the keyboard mark", true);

  // ---- mark 2: drag, rule explanation ----------------------------------------------------------
  const t2 = trajs.length > 1 ? 1 : 0;
  await page.getByTestId(`traj-${t2}`).click();
  await page.getByLabel("A rule").check({ force: true });
  const rule = page.getByRole("textbox", { name: "Rule" });
  await rule.fill("COUNT(speed > 1) > 2");
  const err = page.getByTestId("rule-error");
  await err.waitFor({ timeout: 10_000 });
  const caretCol = await page.getByTestId("rule-caret").getAttribute("data-column");
  check("an invalid rule shows the error at its column", caretCol === "7" && (await err.textContent()).includes("speed"), `column ${caretCol}: ${await err.textContent()}`);
  await shot("05-review-rule-error");
  const ruleText = "COUNT(action = 1) >= 2";
  await rule.fill(ruleText);
  await page.getByTestId("rule-valid").waitFor({ timeout: 10_000 });
  const matches = await page.locator(".tl-cell.match").count();
  check("a valid rule is accepted and its matching steps highlighted", matches > 0, `${matches} matching steps highlighted`);
  const cells = page.locator(".tl-cell");
  const n = await cells.count();
  const box = async (i) => (await cells.nth(i).boundingBox());
  const a = await box(1);
  const b = await box(Math.min(n - 1, 12));
  await page.mouse.move(a.x + a.width / 2, a.y + a.height / 2);
  await page.mouse.down();
  for (let s = 1; s <= 10; s++) await page.mouse.move(a.x + ((b.x - a.x) * s) / 10 + a.width / 2, a.y + a.height / 2);
  const whileDragging = await page.locator(".tl-cell.selected").count();
  await shot("06-review-dragging");
  await page.mouse.up();
  const dragLabel = await page.getByTestId("selection-label").textContent();
  check("dragging selects at most l steps while dragging", whileDragging === l && dragLabel.includes(`Range 1–5 · 5 of at most ${l}`), `${whileDragging} selected; ${dragLabel}`);
  await page.getByTestId("add-mark").click();
  await page.getByTestId("marks").getByText("steps 1–5").waitFor({ timeout: 15_000 });
  check("the dragged mark is added", (await page.getByTestId("marks").locator("li").count()) === 2);
  await shot("07-review-two-marks");

  // ---- read the marks back through the API -------------------------------------------------------
  const marks = (await api(`/runs/${runId}/iterations/1/marks`)).items.sort((x, y) => x.id - y.id);
  const [m1, m2] = marks;
  check("API has the keyboard mark with its range and feature explanation",
    marks.length === 2 && m1.trajectory_id === trajs[0].id && m1.start_step === 7 && m1.end_step === 9 &&
    m1.explanation.kind === "feature" && JSON.stringify(m1.explanation.features) === '["orient"]', JSON.stringify(m1));
  check("API has the dragged mark with its range and rule explanation",
    m2 && m2.trajectory_id === trajs[t2].id && m2.start_step === 1 && m2.end_step === 5 &&
    m2.explanation.kind === "rule" && m2.explanation.rule === ruleText, JSON.stringify(m2));

  // ---- submit and see the next iteration begin ---------------------------------------------------
  await page.getByTestId("submit").click();
  await page.waitForURL(new RegExp(`#/runs/${runId}$`), { timeout: 20_000 });
  await page.locator(".iter-node").nth(1).waitFor({ timeout: TIMEOUT });
  const node2 = await page.locator(".iter-node").nth(1).textContent();
  check("the next iteration begins after submit", node2.trim().startsWith("2"), node2.trim().slice(0, 60));
  await shot("08-dashboard-next-iteration");
  const it1 = await api(`/runs/${runId}/iterations/1`);
  check("iteration 1 left awaiting_feedback after submit", it1.status !== "awaiting_feedback", it1.status);

  // ---- the reviewed iteration shows R_s's shaping once the next iteration exists (when stored) ---
  await page.getByTestId("review-link").first().waitFor({ timeout: TIMEOUT }).catch(() => {});
  await page.goto(`${BASE}/#/runs/${runId}/iterations/1`);
  await page.waitForSelector('[data-testid="player"]');
  const strip = await page.getByTestId("shaping-strip").count();
  const storedShaping = (await api(`/runs/${runId}/iterations/1/trajectories`)).items.some((t) => t.steps.some((x) => typeof x.shaping === "number"));
  check("the reviewed iteration shows the shaping penalty per step once the next iteration exists", strip > 0 && storedShaping,
    `strip ${strip ? "shown" : "missing"}, shaping stored by the worker: ${storedShaping}`);
  await shot("09-review-iteration-1-after");

  // the stop button ends the run
  await page.goto(`${BASE}/#/runs/${runId}`);
  page.once("dialog", (d) => d.accept());
  const stopBtn = page.getByRole("button", { name: "Stop run" });
  await stopBtn.waitFor({ timeout: 10_000 }).catch(() => {});
  if (await stopBtn.count()) {
    await stopBtn.click();
    await page.locator('.run-title [data-status="stopped"]').waitFor({ timeout: 20_000 }).catch(() => {});
    const after = await api(`/runs/${runId}`);
    check("stop ends the run", after.status === "stopped" || after.status === "done", after.status);
  }
  await shot("10-dashboard-stopped");
  await page.goto(`${BASE}/#/runs`);
  await page.getByTestId("runs-table").waitFor();
  await shot("11-runs-list");
  check("no uncaught errors in the page", consoleErrors.filter((e) => !/EventSource|net::ERR/.test(e)).length === 0, consoleErrors.slice(0, 3).join(" | "));
} catch (e) {
  failed = true;
  check("e2e flow ran to the end", false, String(e?.stack ?? e));
  await shot("zz-failure").catch(() => {});
} finally {
  await browser.close();
  rmSync(profile, { recursive: true, force: true });
}
const passed = results.filter((r) => r.ok).length;
const nf = results.length - passed;
console.log(`\ne2e: ${passed} passed, ${nf} failed`);
process.exit(nf || failed ? 1 : 0);
