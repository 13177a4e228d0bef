// Opens each page given on the command line (file:// or http://127.0.0.1 URLs) in Debian's
// headless Chromium through playwright-core and prints, as JSON on stdout, what a reader would
// meet: every <img> (loaded: naturalWidth > 0), every console error, every failed request and
// every response of 400 or more, and every <a href> with whether its target resolves.
//
// A link resolves when: a #fragment names an element of its page; a file: URL names an existing
// file (or folder); an http(s) URL on the page's own origin answers a GET with a status below 400.
// A link to any other origin is listed as "external" and never fetched (the tests run with no
// network); the caller decides what to make of it.
//
// Usage: node check_pages.js [--chromium PATH] URL...   (tests/reports/test_browser.py)
"use strict";

const fs = require("node:fs");
const os = require("node:os");
const path = require("node:path");
const { fileURLToPath } = require("node:url");
const { chromium } = require("playwright-core");

const FLAGS = [
  "--headless",
  "--no-sandbox",
  "--disable-gpu",
  "--disable-quic",
  "--no-first-run",
  "--disable-background-networking",
  "--disable-component-update",
  "--disable-sync",
];

async function checkLink(page, base, href, request) {
  const url = new URL(href, base);
  const here = new URL(base);
  const samePage = url.origin === here.origin && url.pathname === here.pathname && url.search === here.search;
  if (samePage && url.hash) {
    const id = decodeURIComponent(url.hash.slice(1));
    const found = await page.evaluate((i) => document.getElementById(i) !== null, id);
    return { kind: "fragment", ok: found, detail: found ? "" : `no element with id ${id}` };
  }
  if (url.protocol === "file:") {
    const file = fileURLToPath(url);
    return { kind: "file", ok: fs.existsSync(file), detail: fs.existsSync(file) ? "" : `no file ${file}` };
  }
  if ((url.protocol === "http:" || url.protocol === "https:") && url.origin === here.origin) {
    try {
      const res = await request.get(url.href, { maxRedirects: 5, timeout: 15000 });
      return { kind: "http", ok: res.status() < 400, detail: `HTTP ${res.status()}` };
    } catch (err) {
      return { kind: "http", ok: false, detail: String(err.message || err).split("\n")[0] };
    }
  }
  return { kind: "external", ok: null, detail: "not fetched (another origin or scheme)" };
}

async function checkPage(context, target) {
  const page = await context.newPage();
  const consoleErrors = [];
  const failed = [];
  const badResponses = [];
  page.on("console", (msg) => {
    if (msg.type() === "error") {
      const where = msg.location().url;
      consoleErrors.push(where ? `${msg.text()} (${where})` : msg.text());
    }
  });
  page.on("pageerror", (err) => consoleErrors.push(`uncaught: ${err.message}`));
  page.on("requestfailed", (req) => failed.push({ url: req.url(), error: req.failure()?.errorText ?? "" }));
  page.on("response", (res) => {
    if (res.status() >= 400) badResponses.push({ url: res.url(), status: res.status() });
  });
  const response = await page.goto(target, { waitUntil: "load", timeout: 30000 });
  const status = response ? response.status() : null;
  const images = await page.$$eval("img", (imgs) =>
    imgs.map((img) => ({
      src: img.getAttribute("src"),
      url: img.currentSrc || img.src,
      complete: img.complete,
      naturalWidth: img.naturalWidth,
      naturalHeight: img.naturalHeight,
    })),
  );
  const hrefs = await page.$$eval("a[href]", (as) => as.map((a) => a.getAttribute("href")));
  const links = [];
  for (const href of hrefs) {
    const url = new URL(href, page.url()).href;
    links.push({ href, url, ...(await checkLink(page, page.url(), href, context.request)) });
  }
  const title = await page.title();
  await page.close();
  return { url: target, status, title, images, links, consoleErrors, failed, badResponses };
}

async function main() {
  const args = process.argv.slice(2);
  let executablePath = "/usr/bin/chromium";
  if (args[0] === "--chromium") {
    executablePath = args[1];
    args.splice(0, 2);
  }
  if (args.length === 0) {
    process.stderr.write("usage: node check_pages.js [--chromium PATH] URL...\n");
    process.exit(2);
  }
  const profile = fs.mkdtempSync(path.join(os.tmpdir(), "pcavoid-chromium-"));
  const context = await chromium.launchPersistentContext(profile, {
    executablePath,
    headless: true,
    args: FLAGS,
  });
  const started = Date.now();
  const pages = [];
  let userAgent = null;
  try {
    for (const target of args) pages.push(await checkPage(context, target));
    const blank = await context.newPage();
    userAgent = await blank.evaluate(() => navigator.userAgent);
  } finally {
    await context.close();
    fs.rmSync(profile, { recursive: true, force: true });
  }
  process.stdout.write(JSON.stringify({ userAgent, elapsedMs: Date.now() - started, pages }));
}

main().catch((err) => {
  process.stderr.write(`${err.stack || err}\n`);
  process.exit(1);
});
