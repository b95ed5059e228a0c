// The contour-web page in a real browser: Debian's chromium, headless, driven over the DevTools
// protocol by puppeteer-core, against contour-web on a contourd running the simulated cell.
//
//   node --test tests/web/browser.test.mjs      (ctest: web_browser, tests/web/CMakeLists.txt)
//
// Environment: CONTOURD_BIN, CONTOURCTL_BIN, CONTOUR_WEB_BIN (the built programs),
// CONTOURD_SOURCE_DIR (the sample parts), CHROMIUM (default /usr/bin/chromium),
// CONTOUR_WEB_SCREENSHOT (where the mid-trace screenshot goes; default: the temp dir).
import { after, before, describe, it } from "node:test";
import assert from "node:assert/strict";
import { spawn, execFile } from "node:child_process";
import fs from "node:fs";
import net from "node:net";
import os from "node:os";
import path from "node:path";
import { promisify } from "node:util";

// node_modules comes from `npm ci` in tests/web (scripts/test runs it).
const { default: puppeteer } = await import("puppeteer-core").catch((e) => {
  throw new Error(`puppeteer-core is not installed: run \`npm ci --prefix tests/web\` (${e.message})`);
});

const env = (name) => {
  const v = process.env[name];
  if (!v) throw new Error(`${name} is not set (see the header of tests/web/browser.test.mjs)`);
  return v;
};
const CONTOURD = env("CONTOURD_BIN");
const CONTOURCTL = env("CONTOURCTL_BIN");
const CONTOUR_WEB = env("CONTOUR_WEB_BIN");
const SOURCE = env("CONTOURD_SOURCE_DIR");
const CHROMIUM = process.env.CHROMIUM || "/usr/bin/chromium";
const PART = path.join(SOURCE, "sim/parts/square-60.json");
const OPERATOR_TOKEN = "web-test-operator-token-0123456789";
const VIEWER_TOKEN = "web-test-viewer-token-9876543210";

const dir = fs.mkdtempSync(path.join(os.tmpdir(), "contour-web-test-"));
const SCREENSHOT = process.env.CONTOUR_WEB_SCREENSHOT || path.join(dir, "web-view.png");
const sock = `unix:${path.join(dir, "api.sock")}`;
const procs = {};
let browser;
let tcpPort, operatorPort, viewerPort;

function freePort() {
  return new Promise((resolve, reject) => {
    const s = net.createServer();
    s.once("error", reject);
    s.listen(0, "127.0.0.1", () => {
      const { port } = s.address();
      s.close(() => resolve(port));
    });
  });
}

function writeToken(name, token) {
  const p = path.join(dir, name);
  fs.writeFileSync(p, token + "\n", { mode: 0o600 });
  return p;
}

function start(name, bin, args) {
  const log = fs.openSync(path.join(dir, `${name}.log`), "a");  // a restart adds to it
  const p = spawn(bin, args, { stdio: ["ignore", log, log] });
  p.exited = new Promise((resolve) => p.once("exit", (code, sig) => resolve({ code, sig })));
  procs[name] = p;
  return p;
}
const logOf = (name) => fs.readFileSync(path.join(dir, `${name}.log`), "utf8");

async function stop(name) {
  const p = procs[name];
  if (!p || p.exitCode !== null || p.signalCode !== null) return;
  p.kill("SIGTERM");
  await p.exited;
}

const ctl = (...args) =>
  promisify(execFile)(CONTOURCTL, ["--connect", sock, ...args], { timeout: 20000 });

// Readiness: the daemon answers status, contour-web answers /healthz. Polled at 50 ms with a
// deadline; a process that exits meanwhile fails at once with its log.
async function ready(name, probe) {
  const deadline = Date.now() + 20000;
  for (;;) {
    if (procs[name].exitCode !== null) throw new Error(`${name} exited at start:\n${logOf(name)}`);
    try {
      if (await probe()) return;
    } catch {}
    if (Date.now() > deadline) throw new Error(`${name} not ready within 20 s:\n${logOf(name)}`);
    await new Promise((r) => setTimeout(r, 50));
  }
}

function startDaemon() {
  start("contourd", CONTOURD, [
    "--sim", "--sim-speed", "4", "--object", PART, "--listen", sock,
    "--listen", `tcp:127.0.0.1:${tcpPort}`, "--db", path.join(dir, "contours.db"),
    "--operator-token-file", writeToken("operator.token", OPERATOR_TOKEN),
    "--viewer-token-file", writeToken("viewer.token", VIEWER_TOKEN),
  ]);
  return ready("contourd", async () => (await ctl("status")).stdout.length > 0);
}

// Page errors and console errors of every page, checked at the end (and per test where it
// matters): the page must run without either.
const consoleErrors = [];
async function openPage(port, label) {
  const page = await browser.newPage();
  await page.setViewport({ width: 1400, height: 1000 });
  page.on("console", (m) => {
    if (m.type() === "error") consoleErrors.push(`${label}: console: ${m.text()}`);
  });
  page.on("pageerror", (e) => consoleErrors.push(`${label}: page error: ${e.message}`));
  const res = await page.goto(`http://127.0.0.1:${port}/`, { waitUntil: "load" });
  assert.equal(res.status(), 200);
  await page.waitForFunction(() => window.contourWeb && window.contourWeb.wsOpen &&
    window.contourWeb.daemon.connected === true && window.contourWeb.status, { timeout: 15000 });
  return page;
}

const state = (page, fn, arg) => page.evaluate(fn, arg);
const statusOf = (page) => state(page, () => window.contourWeb.status);
// Waits for a predicate on the page's state (evaluated in the page each animation frame).
const until = (page, fn, arg, timeout = 20000) => page.waitForFunction(fn, { timeout, polling: "raf" }, arg);
const idle = (page) => until(page, () => {
  const a = String(window.contourWeb.status.activity || "");
  return a === "ACTIVITY_IDLE" || a === "ACTIVITY_FAULT";
});
const isActivity = (page, name) => until(page, (n) => window.contourWeb.status.activity === n, name);
// Clicks a control of the page and returns contour-web's reply to the request it sent.
async function clickForReply(page, selector) {
  const n = await state(page, () => window.contourWeb.replies.length);
  // In the middle of the window, clear of the pinned header and its banners, then a real click.
  await page.$eval(selector, (el) => el.scrollIntoView({ block: "center" }));
  await page.click(selector);
  await until(page, (k) => window.contourWeb.replies.length > k, n);
  return state(page, (k) => window.contourWeb.replies[k], n);
}
async function clickOk(page, selector) {
  const r = await clickForReply(page, selector);
  assert.ok(r.ok, `${selector}: ${r.code}: ${r.message}`);
  return r;
}
// In the trace phase with some points recorded (by the status: these tests are not about the
// points' stream).
const tracing = (page) => until(page, () =>
  window.contourWeb.status.phase === "PHASE_TRACE" && Number(window.contourWeb.status.point_count) >= 20);

// A failed test keeps the temp dir with the programs' logs, and prints their ends.
let failed = false;
const step = (fn) => async () => {
  try {
    await fn();
  } catch (e) {
    failed = true;
    for (const name of Object.keys(procs)) {
      console.log(`--- ${name}.log (end):\n${logOf(name).split("\n").slice(-15).join("\n")}`);
    }
    throw e;
  }
};

describe("contour-web in a browser", () => {
  let op;

  before(step(async () => {
    [tcpPort, operatorPort, viewerPort] = await Promise.all([freePort(), freePort(), freePort()]);
    await startDaemon();
    start("web-operator", CONTOUR_WEB, ["--connect", sock, "--listen", `127.0.0.1:${operatorPort}`]);
    start("web-viewer", CONTOUR_WEB, [
      "--connect", `tcp:127.0.0.1:${tcpPort}`, "--token-file", path.join(dir, "viewer.token"),
      "--listen", `127.0.0.1:${viewerPort}`,
    ]);
    for (const [name, port] of [["web-operator", operatorPort], ["web-viewer", viewerPort]]) {
      await ready(name, async () => (await fetch(`http://127.0.0.1:${port}/healthz`)).ok);
    }
    browser = await puppeteer.launch({
      executablePath: CHROMIUM, headless: true,
      args: ["--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage"],
    });
    op = await openPage(operatorPort, "operator page");
  }));

  after(async () => {
    if (browser) await browser.close();
    for (const name of Object.keys(procs).reverse()) await stop(name);
    if (failed) console.log(`logs kept in ${dir}`);
    else fs.rmSync(dir, { recursive: true, force: true });
  });

  it("loads with the operator's role, its controls and no console errors", step(async () => {
    const s = await state(op, () => ({
      role: window.contourWeb.role, csrf: window.contourWeb.csrf,
      controls: !document.getElementById("controls").hidden,
      estop: !!document.getElementById("estop").offsetParent,
      config: !!window.contourWeb.config,
    }));
    assert.equal(s.role, "operator");
    assert.ok(s.csrf.length >= 16, `the CSRF token from the meta tag is short: '${s.csrf}'`);
    assert.ok(s.controls, "operator controls hidden on an operator page");
    assert.ok(s.estop, "no visible e-stop button");
    assert.ok(s.config, "no config message received");
    assert.deepEqual(consoleErrors, []);
  }));

  it("draws the outline growing during a trace, every point once, and a screenshot mid-trace", step(async () => {
    await idle(op);
    await clickOk(op, "#start-trace");
    await isActivity(op, "ACTIVITY_TRACING");
    await until(op, () => window.contourWeb.drawn.compensated >= 20);
    const first = await state(op, () => ({
      drawn: window.contourWeb.drawn.compensated, points: window.contourWeb.live.points.length,
      dom: Number(document.getElementById("point-count").textContent),
    }));
    assert.ok(first.dom >= 20, `the point count shown is ${first.dom}`);
    await until(op, (n) => window.contourWeb.drawn.compensated >= n + 120, first.drawn);
    const second = await state(op, () => ({
      drawn: window.contourWeb.drawn.compensated, raw: window.contourWeb.drawn.raw,
      dom: Number(document.getElementById("point-count").textContent),
    }));
    assert.ok(second.dom > first.dom, `point count ${first.dom} -> ${second.dom}`);
    assert.equal(second.raw, second.drawn, "the raw outline is not drawn with the compensated one");
    await op.screenshot({ path: SCREENSHOT });
    await idle(op);
    const end = await state(op, () => {
      const w = window.contourWeb;
      return {
        status: w.status, id: w.live.id, seqs: w.live.points.map((p) => p.seq),
        drawn: w.drawn.compensated,
      };
    });
    assert.equal(end.status.phase, "PHASE_DONE", `the trace ended in ${end.status.phase_name}: ${end.status.message}`);
    assert.equal(end.id, String(end.status.contour_id));
    assert.equal(end.seqs.length, Number(end.status.point_count));
    assert.deepEqual(end.seqs, end.seqs.map((_, i) => end.seqs[0] + i), "points missing, repeated or out of order");
    assert.ok(end.seqs[0] <= 1, `the first point has seq ${end.seqs[0]}`);
    assert.equal(end.drawn, end.seqs.length);
  }));

  it("zooms the table view with the wheel about the cursor, pans by dragging, fits on a double-click", step(async () => {
    const view = () => state(op, () => {
      const v = window.contourWeb.views.table;
      return { scale: v.scale, cx: v.cx, cy: v.cy, auto: v.auto };
    });
    const box = await (await op.$("#table")).boundingBox();
    const x = box.x + box.width / 2, y = box.y + box.height / 2;
    const fitted = await view();
    assert.ok(fitted.auto);
    await op.mouse.move(x, y);
    await op.mouse.wheel({ deltaY: -400 });
    await until(op, (s) => window.contourWeb.views.table.scale > s * 1.2, fitted.scale);
    const zoomed = await view();
    assert.ok(!zoomed.auto, "still fitting after a zoom");
    await op.mouse.down();
    await op.mouse.move(x + 100, y + 50, { steps: 5 });
    await op.mouse.up();
    const panned = await view();
    assert.ok(Math.abs((zoomed.cx - panned.cx) * panned.scale - 100) < 1, `dragged 100 px right: ${JSON.stringify([zoomed, panned])}`);
    assert.ok(Math.abs((panned.cy - zoomed.cy) * panned.scale - 50) < 1, "dragged 50 px down");
    await op.mouse.click(x, y, { clickCount: 2 });
    await until(op, () => window.contourWeb.views.table.auto);
  }));

  it("lists the stored contour with its thumbnail, and its exports download files that parse", step(async () => {
    const id = await state(op, () => window.contourWeb.live.id);
    await until(op, (i) => {
      const c = window.contourWeb.contours.find((c) => String(c.id) === i);
      return c && !c.in_progress && document.querySelector(`li.contour[data-id="${i}"] img.thumb`);
    }, id);
    await until(op, (i) => document.querySelector(`li.contour[data-id="${i}"] img.thumb`).complete, id);
    const thumbWidth = await state(op, (i) => document.querySelector(`li.contour[data-id="${i}"] img.thumb`).naturalWidth, id);
    assert.ok(thumbWidth > 0, "the thumbnail did not load");
    const files = await state(op, async (i) => {
      const out = {};
      for (const a of document.querySelectorAll(`li.contour[data-id="${i}"] .exports a`)) {
        const r = await fetch(a.href);
        out[a.textContent] = {
          status: r.status, disposition: r.headers.get("content-disposition"), text: await r.text(),
        };
      }
      const svg = new DOMParser().parseFromString(out.SVG.text, "image/svg+xml");
      out.SVG.xmlError = svg.getElementsByTagName("parsererror").length > 0;
      out.SVG.root = svg.documentElement.nodeName;
      return out;
    }, id);
    assert.deepEqual(Object.keys(files).sort(), ["CSV", "DXF", "JSON", "SVG"]);
    const info = await state(op, (i) => window.contourWeb.contours.find((c) => String(c.id) === i), id);
    for (const [ext, f] of Object.entries(files)) {
      assert.equal(f.status, 200, `${ext}: HTTP ${f.status}: ${f.text.slice(0, 200)}`);
      assert.match(f.disposition || "", new RegExp(`attachment; filename="contour-${id}\\.${ext.toLowerCase()}"`), ext);
    }
    const rows = files.CSV.text.trim().split(/\r?\n/).filter((l) => !l.startsWith("#"));
    const body = /[a-z]/i.test(rows[0]) ? rows.slice(1) : rows;  // a header line of names
    assert.equal(body.length, Number(info.point_count), "CSV rows");
    for (const r of body) {
      for (const v of r.split(",")) assert.ok(v !== "" && Number.isFinite(Number(v)), `CSV value '${v}' in '${r}'`);
    }
    const json = JSON.parse(files.JSON.text);
    assert.ok(json && typeof json === "object");
    assert.ok(!files.SVG.xmlError, "the SVG does not parse as XML");
    assert.equal(files.SVG.root, "svg");
    for (const s of ["SECTION", "ENTITIES", "ENDSEC", "EOF"]) assert.ok(files.DXF.text.includes(s), `DXF lacks ${s}`);
  }));

  it("shows a stored contour on its own page", step(async () => {
    const id = await state(op, () => window.contourWeb.live.id);
    await op.click(`li.contour[data-id="${id}"] a.name`);
    await until(op, (i) => {
      const cv = window.contourWeb.contourView;
      return cv && cv.id === i && !cv.loading && cv.drawn === cv.points.length;
    }, id);
    const cv = await state(op, () => {
      const v = window.contourWeb.contourView;
      return {
        points: v.points.length, count: Number(v.info.point_count), live: !document.getElementById("live-view").hidden,
        exports: document.querySelectorAll("#cv-exports a").length,
      };
    });
    assert.ok(cv.points > 20 && cv.points === cv.count, `the page has ${cv.points} of the contour's ${cv.count} points`);
    assert.ok(!cv.live, "the live view is still shown");
    assert.equal(cv.exports, 4);
    await op.click("#contour-view a.back");
    await until(op, () => !document.getElementById("live-view").hidden);
  }));

  it("replays the contour in contact and shows the new one's deviation from it", step(async () => {
    const ref = await state(op, () => window.contourWeb.live.id);
    await op.select("#replay-form select[name=contour_id]", ref);
    await op.select("#replay-form select[name=mode]", "contact");
    await clickOk(op, "#replay");
    await isActivity(op, "ACTIVITY_REPLAYING");
    await idle(op);
    await until(op, (r) => window.contourWeb.contours.some((c) => String(c.parent_id) === r && !c.in_progress), ref);
    const id = await state(op, (r) => String(window.contourWeb.contours.find((c) => String(c.parent_id) === r).id), ref);
    await op.click(`li.contour[data-id="${id}"] a.name`);
    await until(op, (i) => {
      const cv = window.contourWeb.contourView;
      return cv && cv.id === i && !cv.loading && cv.drawn === cv.points.length;
    }, id);
    const cv = await state(op, () => {
      const v = window.contourWeb.contourView;
      return {
        reference: v.comparison && String(v.comparison.reference_id),
        deviations: v.comparison ? (v.comparison.deviations || []).length : 0,
        drawn: v.drawnDeviations, heading: document.querySelector("#cv-compare h3")?.textContent || "",
      };
    });
    assert.equal(cv.reference, ref, "no comparison with the reference");
    assert.ok(cv.deviations > 10 && cv.drawn === cv.deviations, `${cv.drawn} of ${cv.deviations} deviations drawn`);
    assert.match(cv.heading, new RegExp(`Deviation from #${ref}`));
    await op.click("#contour-view a.back");
    await until(op, () => !document.getElementById("live-view").hidden);
  }));

  it("shows the fault banner with the fault's message when the part is taken off mid-trace", step(async () => {
    // From here on the traces start near the part (no search): a short approach.
    await op.type("#trace-form input[name=start_x_mm]", "-45");
    await op.type("#trace-form input[name=start_y_mm]", "0");
    await op.type("#trace-form input[name=heading_deg]", "0");
    await clickOk(op, "#start-trace");
    await tracing(op);
    const st = await statusOf(op);
    assert.equal((st.search_lines || []).length, 0, "a trace with a start point searched");
    await ctl("sim", "remove");
    await until(op, () => !document.getElementById("fault-banner").hidden);
    const b = await state(op, () => ({
      code: document.getElementById("fault-code").textContent,
      message: document.getElementById("fault-message").textContent,
      status: window.contourWeb.status,
    }));
    assert.equal(b.code, String(b.status.fault).replace(/^FAULT_/, ""));
    assert.ok(b.message.length > 0 && b.message === b.status.fault_message, `banner message '${b.message}'`);
    await idle(op);
    await ctl("sim", "place", PART);
    await clickOk(op, "#reset-fault");
    await until(op, () => document.getElementById("fault-banner").hidden);
  }));

  it("stops the trace with the page's e-stop", step(async () => {
    await idle(op);
    await clickOk(op, "#start-trace");
    await tracing(op);
    await clickOk(op, "#estop");
    await until(op, () => window.contourWeb.status.fault === "FAULT_ESTOP");
    const n = await state(op, () => Number(window.contourWeb.status.point_count));
    const banner = await state(op, () => {
      const r = document.getElementById("fault-banner").getBoundingClientRect();
      return { code: document.getElementById("fault-code").textContent, inView: r.height > 0 && r.top >= 0 && r.bottom <= innerHeight };
    });
    assert.equal(banner.code, "ESTOP");
    assert.ok(banner.inView, "the fault banner is scrolled out of view");
    // Stopped: the recording ends (no new points while the daemon's clock goes on).
    const t0 = await state(op, () => window.contourWeb.status.tracker_time_s);
    await until(op, (t) => window.contourWeb.status.tracker_time_s > t + 0.5, t0);
    const later = await statusOf(op);
    assert.equal(Number(later.point_count), n, "points still recorded after the e-stop");
    assert.equal(later.activity, "ACTIVITY_FAULT");
    await clickOk(op, "#reset-fault");
    await isActivity(op, "ACTIVITY_IDLE");
  }));

  it("serves a viewer page without controls that cannot start a trace", step(async () => {
    const v = await openPage(viewerPort, "viewer page");
    const s = await state(v, () => ({
      role: window.contourWeb.role, controls: !document.getElementById("controls").hidden,
      estop: !!document.getElementById("estop").offsetParent,
    }));
    assert.equal(s.role, "viewer");
    assert.ok(!s.controls, "a viewer page shows the operator controls");
    assert.ok(s.estop, "no e-stop on the viewer page");
    const before = await statusOf(v);
    const reply = await state(v, () => window.contourWeb.action("start_trace", { mode: "continuous" }));
    assert.equal(reply.ok, false);
    assert.equal(reply.code, "PERMISSION_DENIED", JSON.stringify(reply));
    const now = await statusOf(op);
    assert.equal(now.contour_id, before.contour_id, "a trace started from the viewer page");
    await v.close();
  }));

  it("says when the daemon is gone and recovers when it is back", step(async () => {
    await stop("contourd");
    await until(op, () => !document.getElementById("daemon-banner").hidden);
    const text = await state(op, () => document.getElementById("daemon-banner").textContent);
    assert.match(text, /contourd is not there/);
    await startDaemon();
    await until(op, () => document.getElementById("daemon-banner").hidden && window.contourWeb.daemon.connected);
    const seq0 = await state(op, () => window.contourWeb.statusCount);
    await until(op, (n) => window.contourWeb.statusCount > n + 2, seq0);
    assert.deepEqual(consoleErrors, [], "console errors during the run");
  }));
});
