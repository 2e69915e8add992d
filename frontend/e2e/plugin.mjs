// A plug-in environment in the UI, in real headless Chromium against a running API + worker: MountainCar from
// examples/iters-mountaincar (installed by `make install`) is offered by the new-run form, its review draws
// each step with the generic feature table (position, velocity), a range marked by keyboard with a feature
// explanation is submitted and learned from by the worker. `ITERS_E2E_URL=http://127.0.0.1:8000 node e2e/plugin.mjs`
import { TIMEOUT, api, openBrowser, post, until } from "./harness.mjs";

const BASE = (process.env.ITERS_E2E_URL || "http://127.0.0.1:8000").replace(/\/$/, "");
const { page, check, shot, log, consoleErrors, finish } = await openBrowser("plugin");
let failed = 0;
try {
  await page.goto(`${BASE}/#/new`);
  const radio = page.getByRole("radio", { name: /MountainCar/ });
  await radio.waitFor({ timeout: 20_000 });
  check("the new-run form offers the plug-in environment", await radio.count() === 1);

  const run = await post("/runs", {
    env: "mountaincar", name: "e2e mountaincar", k: 200, n: 1, m: 2, l: 4, p: 50, lmbda: 0.5, seed: 1,
    b0_episodes: 2, eval_episodes: 2, summary_episodes: 2,
    dqn: { policy_kwargs: { net_arch: [16, 16] }, learning_starts: 50, buffer_size: 1000 },
  });
  log(`run ${run.id}`);
  const ready = await until(async () => (await api(`/runs/${run.id}/iterations`)).items[0]?.status === "awaiting_feedback");
  check("the worker trained the plug-in env's first chunk", !!ready);

  await page.goto(`${BASE}/#/runs/${run.id}/iterations/1`);
  const table = page.getByTestId("player").getByTestId("feature-table");
  await table.waitFor({ timeout: 20_000 });
  const rows = await table.locator("tbody tr td:first-child").allTextContents();
  check("the review draws the steps with the generic feature table", rows.join(",") === "position,velocity", rows.join(","));
  await page.getByTestId("traj-0").click();
  await page.locator("body").click({ position: { x: 5, y: 300 } });
  await page.keyboard.press("Home");
  const before = await table.locator("tbody tr").nth(0).locator("td").nth(1).textContent();
  for (let i = 0; i < 3; i++) await page.keyboard.press("ArrowRight");
  const after = await table.locator("tbody tr").nth(0).locator("td").nth(1).textContent();
  check("stepping the player updates the table", before !== after, `${before} → ${after}`);

  await page.getByLabel("A feature").check({ force: true });
  await page.getByRole("checkbox", { name: "velocity" }).check();
  await page.locator("body").click({ position: { x: 5, y: 300 } });
  await page.keyboard.press("Home");
  await page.keyboard.press("[");
  for (let i = 0; i < 3; i++) await page.keyboard.press("ArrowRight");
  await page.keyboard.press("]");
  await page.keyboard.press("Enter");
  await page.getByTestId("marks").getByText("steps 0–3").waitFor({ timeout: 15_000 });
  check("a keyboard mark with a feature explanation is added", true);
  await shot("30-review-plugin-mountaincar");
  await page.getByTestId("submit").click();
  await page.getByTestId("notice").filter({ hasText: "Submitted" }).waitFor({ timeout: 20_000 });
  const done = await until(async () => (await api(`/runs/${run.id}`)).status === "done" || null, TIMEOUT);
  const fb = (await api(`/runs/${run.id}/iterations/1`)).metrics?.feedback ?? {};
  // (that R_s then scores marked windows below unmarked ones is tests/worker/test_integration_plugin.py's check)
  check("the worker applied the mark and fitted R_s on the plug-in env", !!done && fb.marks === 1 && Number.isFinite(fb.val_loss),
    JSON.stringify({ marks: fb.marks, val_loss: fb.val_loss, marked: fb.rs_marked_mean, unmarked: fb.rs_unmarked_mean }));
  const marks = (await api(`/runs/${run.id}/iterations/1/marks`)).items;
  check("the stored mark is the one made", marks.length === 1 && marks[0].start_step === 0 && marks[0].end_step === 3 &&
    JSON.stringify(marks[0].explanation.features) === '["velocity"]', JSON.stringify(marks));
  check("no errors in the page's console", consoleErrors.length === 0, consoleErrors.join(" | "));
} catch (e) {
  check(`no exception (${e?.message ?? e})`, false);
  await shot("30-review-plugin-mountaincar-failure").catch(() => {});
} finally {
  failed = await finish();
}
process.exit(failed ? 1 : 0);
