// End-to-end test in real headless Chromium (playwright-core + Debian's chromium) against a running
// backend + worker: `ITERS_E2E_URL=http://127.0.0.1:8000 npm run e2e`
// (`make test-e2e` starts a throw-away API + worker and sets ITERS_E2E_URL).
//
// Starts a GridWorld run with a tiny k, waits for the review, marks one range by keyboard (feature
// explanation) and one by dragging (rule explanation, after seeing a rule error), submits, sees the
// next iteration begin, then reads the marks back through the API and checks ranges and explanations.
// Screenshots go to e2e/screenshots/. Prints "N passed, M failed" and exits non-zero on a failure.
import { mkdirSync, existsSync } from "node:fs";
import { join, dirname } from "node:path";
import { fileURLToPath } from "node:url";
import { launch } from "./harness.mjs";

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

const { page, consoleErrors, close } = await launch();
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
  const stepNow = Number((await page.getByTestId("step-counter").textContent()).match(/step (\d+)/)[1]);
  check("space plays the trajectory", stepNow > 0, `at step ${stepNow}`);
  const lanes = await page.getByTestId("lane-action").count() + await page.getByTestId("lane-reward").count();
  check("the timeline shows the action and reward lanes with the action numbers", lanes === 2 &&
    (await page.getByTestId("action-legend").textContent()).includes("turn = 1"), await page.getByTestId("action-legend").textContent());
  await page.keyboard.press("End");
  const last = Number((await page.getByTestId("step-counter").textContent()).match(/step (\d+) \/ (\d+)/)[2]);
  const atEnd = (await page.getByTestId("step-counter").textContent()).startsWith(`step ${last}`);
  await page.keyboard.press("Home");
  check("End and Home jump to the last and first step", atEnd && (await page.getByTestId("step-counter").textContent()).startsWith("step 0 "));
  await page.keyboard.press("ArrowRight");
  await page.keyboard.press("ArrowRight");
  await page.keyboard.press("[");
  for (let i = 0; i < 9; i++) await page.keyboard.press("ArrowRight"); // step 11: too long for l
  await page.keyboard.press("]");
  const kbLabel = await page.getByTestId("selection-label").textContent();
  const kbNote = await page.getByTestId("limit-note").textContent().catch(() => "");
  check("keyboard ] beyond l stops the end l steps from the start and says so (as the mouse does)",
    kbLabel.includes(`Range 2–6 · 5 of at most ${l}`) && kbNote.includes(`limited to ${l} steps`), `${kbLabel} ${kbNote}`);
  await page.keyboard.press("Escape");
  for (let i = 0; i < 2; i++) await page.keyboard.press("ArrowLeft");
  await page.keyboard.press("]"); // ] first at step 9 ...
  for (let i = 0; i < 2; i++) await page.keyboard.press("ArrowLeft");
  await page.keyboard.press("["); // ... then [ at 7 → 7–9
  const kb2 = await page.getByTestId("selection-label").textContent();
  check("] before [ makes the range between them", kb2.includes("Range 7–9"), kb2);
  await shot("04-review-keyboard-range");
  await page.keyboard.press("Enter");
  await page.getByTestId("marks").getByText("steps 7–9").waitFor({ timeout: 15_000 });
  check("Enter adds the keyboard mark", true);
  check("the explanation starts afresh for the next mark", !(await page.getByRole("checkbox", { name: "orient" }).isChecked()));

  // ---- mark 2: drag, resize by an edge, Shift-click, rule with an action name, Enter in the rule box --
  const t2 = trajs.length > 1 ? 1 : 0;
  const steps2 = trajs[t2].steps;
  // a step that turns, away from both ends (the range around it is resized and extended below)
  const inner = (i) => i >= 1 && i + 4 < steps2.length;
  let hit = steps2.findIndex((x, i) => inner(i) && x.action_name === "turn");
  if (hit < 0) hit = steps2.findIndex((_, i) => inner(i));
  const actName = steps2[hit].action_name;
  await page.getByTestId(`traj-${t2}`).click();
  await page.getByLabel("A rule").check({ force: true });
  const rule = page.getByRole("textbox", { name: "Rule" });
  await rule.fill("COUNT(speed > 1) > 2");
  const err = page.getByTestId("rule-error");
  await err.waitFor({ timeout: 10_000 });
  const caretCol = await page.getByTestId("rule-caret").getAttribute("data-column");
  check("an invalid rule shows the error at its column", caretCol === "7" && (await err.textContent()).includes("speed"), `column ${caretCol}: ${await err.textContent()}`);
  await shot("05-review-rule-error");
  await page.getByTestId("rule-help").locator("summary").click();
  const helpText = await page.getByTestId("rule-help-actions").textContent();
  check("the rule grammar help lists this env's actions as name = number", helpText.includes("forward = 0") && helpText.includes("turn = 1"), helpText);
  const ruleText = `COUNT(action == ${actName}) >= 1`;
  await rule.fill(ruleText);
  await page.getByTestId("rule-valid").waitFor({ timeout: 10_000 });
  const matches = await page.locator(".tl-cell.match").count();
  check("a rule naming an action is accepted and its matching steps highlighted", matches > 0, `${ruleText}: ${matches} matching steps highlighted`);
  const sentence = await page.getByTestId("rule-description").textContent();
  const expected = `In a window of up to ${l} consecutive steps, the action is ${actName} on at least one step.`;
  check("a valid rule is read back as a plain sentence with the action's name and the window l", sentence === expected, sentence);
  await shot("05b-review-rule-description");
  const cells = page.locator(".tl-cell");
  const n = await cells.count();
  const box = async (i) => (await cells.nth(Math.max(0, Math.min(n - 1, i)))).boundingBox();
  const centre = (b) => [b.x + b.width / 2, b.y + b.height / 2];
  const a = await box(hit);
  const b = await box(hit + 11);
  await page.mouse.move(...centre(a));
  await page.mouse.down();
  for (let s = 1; s <= 10; s++) await page.mouse.move(a.x + ((b.x - a.x) * s) / 10 + a.width / 2, a.y + a.height / 2);
  const whileDragging = await page.locator(".tl-cell.selected").count();
  await shot("06-review-dragging");
  await page.mouse.up();
  const dragEnd = Math.min(n - 1, hit + l - 1);
  const dragLabel = await page.getByTestId("selection-label").textContent();
  check("dragging selects at most l steps while dragging", whileDragging === dragEnd - hit + 1 && dragLabel.includes(`Range ${hit}–${dragEnd}`), `${whileDragging} selected; ${dragLabel}`);
  // hover tells the step's details
  await page.mouse.move(...centre(await box(hit)));
  const hoverText = await page.getByTestId("tl-hover").textContent();
  check("hovering a step tells its action and reward", hoverText.includes(`step ${hit}`) && hoverText.includes(`action ${actName}`) && hoverText.includes("R_env"), hoverText);
  // drag the end edge back to hit+2, then Shift-click one step before the start
  const endTo = Math.min(n - 1, hit + 2);
  const handle = await page.getByTestId("tl-handle-end").boundingBox();
  await page.mouse.move(handle.x + handle.width / 2, handle.y + handle.height / 2);
  await page.mouse.down();
  await page.mouse.move(...centre(await box(endTo)), { steps: 4 });
  await page.mouse.up();
  const resized = await page.getByTestId("selection-label").textContent();
  check("a range is resized by dragging its edge", resized.includes(`Range ${hit}–${endTo}`), resized);
  // Shift-click one step before the start: the range grows from its end; then after the end: from its start
  const from = hit - 1;
  await page.keyboard.down("Shift");
  await page.mouse.click(...centre(await box(from)));
  const extendedBack = await page.getByTestId("selection-label").textContent();
  await page.mouse.click(...centre(await box(endTo + 1)));
  await page.keyboard.up("Shift");
  const extended = await page.getByTestId("selection-label").textContent();
  check("Shift-click extends the range at either end", extendedBack.includes(`Range ${from}–${endTo}`) && extended.includes(`Range ${from}–${endTo + 1}`), `${extendedBack}; ${extended}`);
  await shot("06b-review-resized-range");
  // ---- what the drafted mark will add: the worker's augmentation, on the run's stored buffer ----------
  await page.getByTestId("preview-augmentation").click();
  await page.getByTestId("preview-result").waitFor({ timeout: 20_000 });
  const previewText = await page.getByTestId("preview-result").textContent();
  const previewWindows = await page.getByTestId("preview-window").count();
  check("Preview augmentation shows the windows the drafted mark adds and the stored windows it re-counts",
    previewText.includes("Adds 200 windows") && previewWindows > 0 && (await page.getByTestId("preview-recount").count()) === 1,
    previewText.slice(0, 240));
  await shot("06c-review-augmentation-preview");
  await rule.focus();
  await page.keyboard.press("Enter");
  await page.getByTestId("marks").getByText(`steps ${from}–${endTo + 1}`).waitFor({ timeout: 15_000 });
  check("Enter in the rule box adds the mark", (await page.getByTestId("marks").locator("li").count()) === 2);
  await shot("07-review-two-marks");

  // ---- read the marks back through the API -------------------------------------------------------
  let marks = (await api(`/runs/${runId}/iterations/1/marks`)).items.sort((x, y) => x.id - y.id);
  const [m1, m2] = marks;
  check("API has the keyboard mark with its range and feature explanation",
    marks.length === 2 && m1.trajectory_id === trajs[0].id && m1.start_step === 7 && m1.end_step === 9 &&
    m1.explanation.kind === "feature" && JSON.stringify(m1.explanation.features) === '["orient"]', JSON.stringify(m1));
  check("API has the dragged, resized and extended mark with its rule as typed",
    m2 && m2.trajectory_id === trajs[t2].id && m2.start_step === from && m2.end_step === endTo + 1 &&
    m2.explanation.kind === "rule" && m2.explanation.rule === ruleText, JSON.stringify(m2));

  // ---- remove, undo, redo; select in the list; move to another trajectory with one PATCH ---------
  await page.getByRole("button", { name: `Remove mark ${from}–${endTo + 1}` }).click();
  await page.getByTestId("marks").locator("li").nth(1).waitFor({ state: "detached", timeout: 10_000 });
  await page.locator("body").click({ position: { x: 5, y: 300 } });
  await page.keyboard.press("Control+z");
  await page.getByTestId("marks").getByText(`steps ${from}–${endTo + 1}`).waitFor({ timeout: 10_000 });
  check("Ctrl+Z brings a removed mark back", (await api(`/runs/${runId}/iterations/1/marks`)).total === 2);
  await page.getByTestId("marks").getByText("steps 7–9").click();
  const heading = await page.getByTestId("mark-panel").locator("h3").textContent();
  const selLabel = await page.getByTestId("selection-label").textContent();
  check("a click on a mark in the list selects it for editing in place (no copy)",
    heading === "Edit mark 1" && selLabel.includes("Range 7–9") && (await api(`/runs/${runId}/iterations/1/marks`)).total === 2, `${heading}; ${selLabel}`);
  const t3 = trajs.length > 2 ? 2 : t2;
  await page.getByTestId(`traj-${t3}`).click(); // the button keeps the focus
  await page.keyboard.press("Home");
  await page.keyboard.press("[");
  await page.keyboard.press("ArrowRight");
  await page.keyboard.press("ArrowRight");
  await page.keyboard.press("]");
  await shot("07b-review-move-mark");
  await page.keyboard.press("Enter"); // on the focused trajectory button: updates the mark, does not pick the trajectory again
  await page.getByTestId("marks").getByText(`trajectory #${t3 + 1} · steps 0–2`).waitFor({ timeout: 10_000 });
  marks = (await api(`/runs/${runId}/iterations/1/marks`)).items;
  const moved = marks.find((x) => x.id === m1.id);
  check("Enter on a focused trajectory button moves the selected mark there with one PATCH (same id)",
    marks.length === 2 && moved && moved.trajectory_id === trajs[t3].id && moved.start_step === 0 && moved.end_step === 2, JSON.stringify(moved));

  // ---- at 800 px the mark panel sits right under the timeline --------------------------------------
  await page.setViewportSize({ width: 800, height: 900 });
  await page.waitForTimeout(300);
  const tl = await page.getByTestId("timeline").boundingBox();
  const panel = await page.getByTestId("mark-panel").boundingBox();
  const gap = panel.y - (tl.y + tl.height);
  check("at 800 px the mark panel is right under the timeline", gap >= 0 && gap < 160, `gap ${Math.round(gap)} px`);
  await shot("07c-review-800px");
  await page.setViewportSize({ width: 1440, height: 960 });

  // ---- submit and see the next iteration begin ---------------------------------------------------
  await page.getByTestId("submit").click();
  // the review stays open after a submit (it shows what the refit changed); the dashboard shows what follows
  await page.getByTestId("notice").filter({ hasText: "Submitted" }).waitFor({ timeout: 20_000 });
  await page.goto(`${BASE}/#/runs/${runId}`);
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

  // ---- stop, see it stopped everywhere, resume -----------------------------------------------------
  await page.goto(`${BASE}/#/runs/${runId}`);
  page.once("dialog", (d) => d.accept());
  const stopBtn = page.getByRole("button", { name: "Stop run" });
  await stopBtn.waitFor({ timeout: 10_000 }).catch(() => {});
  if (await stopBtn.count()) {
    await stopBtn.click();
    await page.locator('.run-title [data-status="stopped"]').waitFor({ timeout: 20_000 }).catch(() => {});
    const after = await api(`/runs/${runId}`);
    check("stop ends the run", after.status === "stopped" || after.status === "done", after.status);
    if (after.status === "stopped") {
      const its = (await api(`/runs/${runId}/iterations`)).items;
      const lastIt = its.sort((x, y) => x.index - y.index).at(-1);
      const nodeStatus = await page.locator(".iter-node").last().locator("[data-status]").getAttribute("data-status");
      check("the dashboard shows the last iteration of the stopped run as stopped", lastIt.status === "done" || nodeStatus === "stopped", `${lastIt.status} shown as ${nodeStatus}`);
      check("the dashboard offers Resume and no review", (await page.getByTestId("resume-run").count()) === 1 && (await page.getByTestId("review-link").count()) === 0);
      await shot("10-dashboard-stopped");
      await page.goto(`${BASE}/#/runs/${runId}/iterations/${lastIt.index}`);
      await page.getByTestId("review-read-only").waitFor({ timeout: 10_000 });
      const why = await page.getByTestId("review-read-only").textContent();
      const addDisabled = (await page.getByTestId("add-mark").count()) === 0 || (await page.getByTestId("add-mark").isDisabled());
      check("the review of a stopped run is read-only and says why", why.includes("stopped") && addDisabled, why);
      await shot("10b-review-stopped");
      await page.getByTestId("resume-run").click();
      await page.getByTestId("resume-run").waitFor({ state: "detached", timeout: 20_000 });
      const resumed = await api(`/runs/${runId}`);
      check("Resume continues the stopped run", resumed.status !== "stopped", resumed.status);
      // it trains on and offers the review again
      await page.goto(`${BASE}/#/runs/${runId}`);
      await page.getByTestId("review-link").first().waitFor({ timeout: TIMEOUT }).catch(() => {});
      const again = await page.getByTestId("review-link").count();
      check("the resumed run reaches a review again", again > 0 || (await api(`/runs/${runId}`)).status === "done");
      await shot("10c-dashboard-resumed");
    }
  } else {
    await shot("10-dashboard-stopped");
  }
  // ---- fork the latest iteration that can branch: the fork's review of it, with no marks yet ---------
  await page.goto(`${BASE}/#/runs/${runId}`);
  await page.getByTestId("branch-points").waitFor({ timeout: 10_000 });
  const forks = page.locator('[data-testid^="fork-"]');
  if (await forks.count()) {
    const forkAt = Number((await forks.last().getAttribute("data-testid")).slice(5));
    await forks.last().click();
    await page.waitForURL(new RegExp(`#/runs/\\d+/iterations/${forkAt}$`), { timeout: 20_000 }).catch(() => {});
    const forkId = Number((page.url().match(/#\/runs\/(\d+)\//) ?? [])[1]);
    const forked = forkId && forkId !== runId ? await api(`/runs/${forkId}`) : null;
    const forkMarks = forked ? (await api(`/runs/${forkId}/iterations/${forkAt}/marks`)).total : -1;
    check("Fork here opens a new run's review of that iteration, from the same agent and without its marks",
      !!forked && forked.parent_run_id === runId && forked.forked_from_iteration === forkAt && forkMarks === 0,
      JSON.stringify(forked && { id: forked.id, parent: forked.parent_run_id, at: forked.forked_from_iteration, forkMarks }));
    await page.goto(`${BASE}/#/runs/${forkId}`);
    await page.getByTestId("branch-chart").waitFor({ timeout: 15_000 }).catch(() => {});
    check("the fork's dashboard charts the branch family", (await page.getByTestId("branch-list").locator("li").count()) === 2);
    await shot("10d-dashboard-fork");
  } else {
    check("the dashboard offers a fork of an iteration", false, "no Fork here button");
  }
  await page.goto(`${BASE}/#/runs`);
  await page.getByTestId("runs-table").waitFor();
  await shot("11-runs-list");
  check("no uncaught errors in the page", consoleErrors.filter((e) => !/EventSource|net::ERR/.test(e)).length === 0, consoleErrors.slice(0, 3).join(" | "));
} catch (e) {
  failed = true;
  check("e2e flow ran to the end", false, String(e?.stack ?? e));
  await shot("zz-failure").catch(() => {});
} finally {
  await close();
}
const passed = results.filter((r) => r.ok).length;
const nf = results.length - passed;
console.log(`\ne2e: ${passed} passed, ${nf} failed`);
process.exit(nf || failed ? 1 : 0);
