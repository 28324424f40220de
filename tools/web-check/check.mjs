// Usage: node check.mjs URL BED OUT_DIR [TIMEOUT_S]
//
// Opens the page of `ptbd web` in headless Chromium (/usr/bin/chromium) with every request
// outside the page's own origin refused, waits until bed BED's card shows LOADED (then writes
// OUT_DIR/ready, for the caller to start the run), RUNNING and then
// FINISHED with its last result, takes a screenshot at each (OUT_DIR/running.png,
// OUT_DIR/finished.png), and prints one JSON object: the states the page showed, the texts of
// the card, the requests it made elsewhere (none expected), the page's JS heap and its CPU time
// per second of wall time (Chromium's Performance metrics).
import { writeFileSync } from "node:fs";
import { chromium } from "playwright-core";

const [url, bed, out, timeoutArg] = process.argv.slice(2);
const timeout = Number(timeoutArg || 180) * 1000;
const origin = new URL(url).origin;
const browser = await chromium.launch({
  executablePath: "/usr/bin/chromium",
  args: ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync"],
});
const result = { external: [], errors: [] };
try {
  const page = await browser.newPage({ viewport: { width: 1280, height: 820 } });
  page.on("pageerror", (e) => result.errors.push(String(e)));
  await page.route("**/*", (route) => {
    const u = route.request().url();
    if (u.startsWith(origin)) return route.continue();
    result.external.push(u);
    return route.abort();
  });
  const cdp = await page.context().newCDPSession(page);
  await cdp.send("Performance.enable");
  const metrics = async () =>
    Object.fromEntries((await cdp.send("Performance.getMetrics")).metrics.map((m) => [m.name, m.value]));
  await page.goto(url);
  const card = `[data-bed="${bed}"]`;
  const stateIs = (s) =>
    page.waitForFunction(
      ([sel, s]) => document.querySelector(sel + " .state")?.textContent === s,
      [card, s], { timeout, polling: 50 });
  // The page is live before the run is started: OUT_DIR/ready says so.
  await stateIs("LOADED");
  writeFileSync(`${out}/ready`, "LOADED\n");
  await stateIs("RUNNING");
  const m0 = await metrics();
  const t0 = Date.now();
  await page.waitForTimeout(3000);
  const m1 = await metrics();
  result.cpu_s_per_s = (m1.TaskDuration - m0.TaskDuration) / ((Date.now() - t0) / 1000);
  result.js_heap_mb = m1.JSHeapUsedSize / 1e6;
  result.running = await page.locator(card).innerText();
  await page.screenshot({ path: `${out}/running.png` });
  await stateIs("FINISHED");
  await page.waitForFunction(
    (sel) => document.querySelector(sel + " .result")?.textContent.includes("Last result"),
    card, { timeout, polling: 100 });
  result.seen = await page.locator(`${card} .seen`).innerText();
  result.work = await page.locator(`${card} .work`).innerText();
  result.result = await page.locator(`${card} .result`).innerText();
  result.finished = await page.locator(card).innerText();
  result.js_heap_mb_end = (await metrics()).JSHeapUsedSize / 1e6;
  await page.screenshot({ path: `${out}/finished.png`, fullPage: true });
} catch (e) {
  result.errors.push(String(e));
} finally {
  await browser.close();
}
console.log(JSON.stringify(result));
