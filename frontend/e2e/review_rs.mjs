// R_s where one marks, waits that say what they are, one step numbering — in real headless Chromium
// against a running API + worker (`ITERS_E2E_URL=… node e2e/review_rs.mjs`; `make test-e2e` runs it
// after run.mjs). As a person would: a second run queues behind the first and says so; the dashboard
// names each phase with its figure; on the current iteration (which trains with the R_s of the one
// before) the λ·R_s lane and the shaped return are there; one marks a range, undoes, redoes, resizes it
// by an edge and explains it, submits, and sees λ·R_s change on those steps on the same page; the marks
// CSV numbers the steps as the timeline does; the dashboard charts what the feedback did; the new-run
// form estimates a run from the speed this machine measured. Screenshots: e2e/screenshots/3x-*.png.
import { api, BASE, openBrowser, post, TIMEOUT, until } from "./harness.mjs";

const K_A = 3000;
const SMALL_DQN = { policy_kwargs: { net_arch: [32, 32] }, learning_starts: 50, buffer_size: 5000 };
const runBody = (name, k, n, seed) => ({
  name, env: "gridworld", k, n, m: 3, l: 5, p: 200, lmbda: 0.1, seed, dqn: SMALL_DQN,
  b0_episodes: 100, summary_episodes: 5, eval_episodes: 5, rs_scale_inputs: true,
});

const { page, check, shot, log, consoleErrors, finish } = await openBrowser("e2e review_rs");
let crashed = false;
const phases = new Map(); // phase -> the last figure the API gave while the run was in it
let polling = true;

const cells = () => page.locator(".tl-cell");
const centre = async (i) => {
  const b = await cells().nth(i).boundingBox();
  return [b.x + b.width / 2, b.y + b.height / 2];
};
async function drag(from, to) {
  await page.mouse.move(...(await centre(from)));
  await page.mouse.down();
  await page.mouse.move(...(await centre(to)), { steps: 4 });
  await page.mouse.up();
}
const laneValues = async (testid, from, to) => {
  const out = [];
  for (let i = from; i <= to; i++) {
    const v = await page.getByTestId(testid).locator(".tl-shape").nth(i).getAttribute("data-value");
    out.push(v === null ? null : Number(v));
  }
  return out;
};
const sum = (xs) => xs.reduce((s, x) => s + (x ?? 0), 0);
const bodyFocus = () => page.locator("body").click({ position: { x: 5, y: 300 } });

try {
  // ---- a run that works, a second that waits behind it -------------------------------------------
  // k long enough that the first chunk is still training when the dashboards below are opened
  const a = await post("/runs", runBody("e2e R_s where you mark", K_A, 3, 5));
  const b = await post("/runs", runBody("e2e queued behind it", 200, 1, 6));
  log(`runs ${a.id} (working) and ${b.id} (queued)`);
  const poll = (async () => {
    while (polling) {
      const act = await api(`/runs/${a.id}/activity`).catch(() => null);
      if (act && act.total) phases.set(act.phase, `${act.done}/${act.total} ${act.unit}`);
      await new Promise((r) => setTimeout(r, 150));
    }
  })();

  await page.goto(`${BASE}/#/runs/${b.id}`);
  const queued = page.locator('[data-testid="activity"][data-phase="waiting"]');
  await queued.waitFor({ timeout: 30_000 }).catch(() => {});
  const queuedText = (await queued.count()) ? await queued.textContent() : "";
  const queuedApi = await api(`/runs/${b.id}/activity`);
  check("a run waiting for the worker says it is queued and where", /Queued: waiting for a worker, (next|\d+(st|nd|rd|th)) in line/.test(queuedText),
    `${queuedText} (API: ${JSON.stringify(queuedApi)})`);
  await shot("30-dashboard-queued");
  await post(`/runs/${b.id}/stop`);

  await page.goto(`${BASE}/#/runs/${a.id}`);
  const working = page.locator('[data-testid="activity"]').filter({ hasText: / \/ \d/ });
  await working.first().waitFor({ timeout: 60_000 }).catch(() => {});
  const workingText = (await working.count()) ? await working.first().textContent() : "";
  check("the dashboard names the phase with its own progress figure", /(Building B⁽⁰⁾|Training|Unrolling the summary|Evaluating): [\d.,k]+ \/ [\d.,k]+ (episodes|steps)/.test(workingText), workingText);
  await shot("31-dashboard-phase");
  await until(async () => (await api(`/runs/${a.id}/iterations/1`).catch(() => ({}))).status === "awaiting_feedback", TIMEOUT);
  // (the summary and evaluation of 5 episodes are over between two polls: their reports are unit-tested)
  check("the worker reported B⁽⁰⁾ in episodes and the chunk in steps",
    phases.get("b0")?.endsWith("/100 episodes") && phases.get("training")?.endsWith(`/${K_A} steps`),
    JSON.stringify(Object.fromEntries(phases)));

  // ---- iteration 1: nothing learned yet; one mark, submit, stay ---------------------------------
  await page.goto(`${BASE}/#/runs/${a.id}/iterations/1`);
  await page.waitForSelector('[data-testid="player"]');
  check("iteration 1 says its agent trained on R_env alone (no R_s yet)", (await page.getByTestId("shaped-return").textContent()).includes("no feedback learned yet"));
  await page.getByTestId("traj-0").click();
  await page.getByLabel("The actions").check({ force: true });
  await drag(2, 5);
  await bodyFocus();
  await page.keyboard.press("Enter");
  await page.getByTestId("marks").getByText("steps 2–5").waitFor({ timeout: 15_000 });
  await page.getByTestId("submit").click();
  await page.locator('[data-testid="feedback-outcome"][data-state="done"]').waitFor({ timeout: TIMEOUT });
  check("after the submit of iteration 1 the page stays and shows the change on the mark", page.url().endsWith(`/runs/${a.id}/iterations/1`) &&
    (await page.getByTestId("mark-effect").textContent()).startsWith("λ·R_s on these 4 steps: 0.000 → −"), await page.getByTestId("mark-effect").textContent());
  await page.getByTestId("next-review").waitFor({ timeout: TIMEOUT });
  await page.getByTestId("next-review").click();

  // ---- the current iteration: λ·R_s in force where one marks ------------------------------------
  await page.waitForURL(new RegExp(`#/runs/${a.id}/iterations/2$`));
  await page.waitForSelector('[data-testid="player"]');
  await page.getByTestId("traj-0").click();
  const length = await cells().count();
  const inForce = await laneValues("shaping-before-strip", 0, length - 1);
  check("the current iteration shows λ·R_s per step under the R_s it trained with", inForce.every((v) => typeof v === "number") && inForce.some((v) => v < 0),
    `${inForce.length} steps, min ${Math.min(...inForce).toFixed(3)}`);
  const shaped = await page.getByTestId("shaped-return").textContent();
  check("and the shaped return it was trained on", /λ·Σ R_s −[\d.]+ · shaped return −?[\d.]+/.test(shaped), shaped);
  await page.mouse.move(...(await centre(3)));
  const hover = await page.getByTestId("tl-hover").textContent();
  check("hovering a step tells its λ·R_s", hover.includes("step 3") && /λ·R_s [−-]\d/.test(hover), hover);
  // playback speed: the same second of play goes further at 4× than at 1×
  const played = async (speed) => {
    await page.getByLabel("Playback speed").selectOption(String(speed));
    await bodyFocus();
    await page.keyboard.press("Home");
    await page.keyboard.press(" ");
    await page.waitForTimeout(1500);
    await page.keyboard.press(" ");
    return Number((await page.getByTestId("step-counter").textContent()).match(/step (\d+)/)[1]);
  };
  const at1 = await played(1);
  const at4 = await played(4);
  check("playback speed: 4× plays further than 1× in the same time", at4 > 2 * at1 && at1 > 0, `1×: step ${at1}, 4×: step ${at4}`);
  await page.getByLabel("Playback speed").selectOption("1");
  await bodyFocus();
  await page.keyboard.press("Home");
  check("the timeline, the player and the hover count steps from 0", (await page.locator(".timeline-ticks span").first().textContent()) === "0" &&
    (await page.getByTestId("step-counter").textContent()).startsWith("step 0 "));

  // mark, undo, redo, resize by the end edge, explain, save
  await page.getByLabel("The actions").check({ force: true });
  await drag(6, 8);
  await bodyFocus();
  await page.keyboard.press("Enter");
  await page.getByTestId("marks").getByText("steps 6–8").waitFor({ timeout: 15_000 });
  await page.keyboard.press("Control+z");
  await page.getByTestId("marks").getByText("steps 6–8").waitFor({ state: "detached", timeout: 10_000 });
  const afterUndo = (await api(`/runs/${a.id}/iterations/2/marks`)).total;
  await page.keyboard.press("Control+Shift+z");
  await page.getByTestId("marks").getByText("steps 6–8").waitFor({ timeout: 10_000 });
  check("Ctrl+Z takes the new mark back, Ctrl+Shift+Z brings it again", afterUndo === 0 && (await api(`/runs/${a.id}/iterations/2/marks`)).total === 1);
  await page.getByTestId("marks").getByText("steps 6–8").click();
  const handle = await page.getByTestId("tl-handle-end").boundingBox();
  await page.mouse.move(handle.x + handle.width / 2, handle.y + handle.height / 2);
  await page.mouse.down();
  await page.mouse.move(...(await centre(9)), { steps: 4 });
  await page.mouse.up();
  await page.getByLabel("A feature").check({ force: true });
  await page.getByRole("checkbox", { name: "orient" }).check();
  await page.getByTestId("add-mark").click();
  await page.getByTestId("marks").getByText("steps 6–9").waitFor({ timeout: 15_000 });
  const [mark] = (await api(`/runs/${a.id}/iterations/2/marks`)).items;
  check("the mark is resized by its edge and explained, in place (one mark)", mark && mark.start_step === 6 && mark.end_step === 9 &&
    mark.explanation.kind === "feature" && JSON.stringify(mark.explanation.features) === '["orient"]', JSON.stringify(mark));
  const csv = await api(`/runs/${a.id}/export?format=csv&table=marks`).catch((e) => String(e));
  const row = csv.split("\n").map((l) => l.split(",")).find((r) => r[2] === String(mark.id));
  check("the marks CSV numbers the steps as the timeline does", !!row && row[5] === "6" && row[6] === "9", row?.join(",") ?? csv.slice(0, 200));
  const before = await laneValues("shaping-before-strip", 6, 9);
  await shot("32-review-current-iteration-marked");

  // submit: the refit's change on exactly those steps, on this page
  await page.getByTestId("submit").click();
  await page.locator('[data-testid="feedback-outcome"][data-state="done"]').waitFor({ timeout: TIMEOUT });
  await page.getByTestId("shaping-strip").waitFor({ timeout: 30_000 });
  const after = await laneValues("shaping-strip", 6, 9);
  const effect = (await api(`/runs/${a.id}/iterations/2`)).metrics.feedback.mark_effects.find((e) => e.mark_id === mark.id);
  const shown = await page.getByTestId("mark-effect").textContent();
  check("after the submit, on the same page, λ·R_s on the marked steps changed and the mark says by how much",
    page.url().endsWith(`/runs/${a.id}/iterations/2`) && Math.abs(sum(after) - sum(before)) > 1e-3 &&
      Math.abs(effect.before - sum(before)) < 1e-3 && Math.abs(effect.after - sum(after)) < 1e-3 &&
      shown.includes(`${effect.before < 0 ? "−" : ""}${Math.abs(effect.before).toFixed(3)} → ${effect.after < 0 ? "−" : ""}${Math.abs(effect.after).toFixed(3)}`),
    `before ${before.map((v) => v.toFixed(3))} → after ${after.map((v) => v.toFixed(3))}; ${shown}`);
  const outcome = await page.getByTestId("effect-marked").textContent();
  check("what the feedback did: marked steps against unmarked ones", /marked steps \(\d+\): −?[\d.]+ → −?[\d.]+/.test(outcome), outcome);
  await shot("33-review-after-submit-change");

  // ---- the dashboard charts what the feedback did; the form estimates a run ----------------------
  await page.goto(`${BASE}/#/runs/${a.id}`);
  await page.getByTestId("feedback-chart").waitFor();
  // the chart fills once the iterations are read
  const charted = (await until(async () => {
    const n = Number(await page.getByTestId("feedback-chart").getAttribute("data-iterations"));
    return n >= 2 ? n : 0;
  }, 15_000)) ?? 0;
  check("the dashboard charts the feedback of each refitted iteration", charted === 2 && (await page.locator('[data-testid="feedback-chart"] svg').count()) >= 2, `${charted} iterations`);
  await page.getByTestId("feedback-chart").scrollIntoViewIfNeeded();
  await shot("34-dashboard-feedback-chart");
  await post(`/runs/${a.id}/stop`).catch(() => {});

  await page.goto(`${BASE}/#/new`);
  await page.getByRole("radio", { name: /GridWorld/ }).check({ force: true });
  await page.getByTestId("run-estimate").waitFor({ timeout: 10_000 });
  const est = await page.getByTestId("run-estimate").textContent();
  const speed = await api("/envs/gridworld/speed");
  check("the new-run form estimates the run from this machine's measured speed", /^≈ [\d.]+ (s|min|h) for k × n = 20000 × \d+ training steps/.test(est) && speed.chunks >= 2 && speed.steps_per_s > 0,
    `${est.slice(0, 160)} (measured: ${JSON.stringify(speed)})`);
  await shot("35-new-run-estimate");
  check("no uncaught errors in the page", consoleErrors.filter((e) => !/EventSource|net::ERR/.test(e)).length === 0, consoleErrors.slice(0, 3).join(" | "));
  polling = false;
  await poll;
} catch (e) {
  crashed = true;
  check("the flow ran to the end", false, String(e?.stack ?? e));
  await shot("3z-failure").catch(() => {});
} finally {
  polling = false;
}
const failed = await finish();
process.exit(failed || crashed ? 1 : 0);
