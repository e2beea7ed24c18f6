"""The dashboard in real headless Chromium against real processes on loopback.

Router + gateway + one simulated AGV stack (laser, fusion, safety, sim-agv; camera when its
model is trained) started with the same helper as tests/system. Decisions are seeded through
the real ingest path: HTTP pick requests answered by the AGV's safety service over Zenoh, and
outcomes reported through the API. Done-when of issue 8: the overview shows the values of
GET /api/v1/kpis, a new decision appears in the live feed within 2 s, the detail page renders
its four pictures, and the browser console stays free of errors.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import time
from decimal import ROUND_HALF_UP, Decimal
from pathlib import Path

import httpx
import pytest
import yaml

from forksight.bus.procs import Fleet

pytestmark = [pytest.mark.integration, pytest.mark.browser, pytest.mark.timeout(150)]

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]
AGV = "d1"
CONFIG = {
    "site": "dashtest",
    "laser": {"scans": 1},
    "fusion": {"wait_camera_s": 0.1},
    "safety": {"stale_s": 3.0, "require": ["laser", "fusion"]},
    "gateway": {"pick_timeout_s": 3.0, "synchronous": "NORMAL"},
    "sim": {"mission": False, "laser_hz": 2.0, "odom_hz": 5.0, "seed": 3},
}
SHOTS = os.environ.get("FORKSIGHT_DASHBOARD_SCREENSHOTS")  # directory, to refresh docs


def wait_for(pred, timeout: float, what: str, step: float = 0.2):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        v = pred()
        if v:
            return v
        time.sleep(step)
    raise AssertionError(f"timed out waiting for {what}")


def pick(url: str) -> dict:
    r = httpx.post(f"{url}/api/v1/agvs/{AGV}/pick-requests", json={}, timeout=15)
    assert r.status_code == 200, r.text
    return r.json()


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    from services.camera.identifier import DetectorConfig

    d = tmp_path_factory.mktemp("dashfleet")
    (d / "agv.yaml").write_text(yaml.safe_dump(CONFIG))
    f = Fleet(d, config=d / "agv.yaml")
    services = ["laser", "fusion", "safety", "sim-agv"]
    if Path(DetectorConfig().model).is_file():
        services.insert(1, "camera")
    try:
        f.start_router()
        f.start_gateway()
        f.start_agv(AGV, services)

        def up() -> bool:
            a = httpx.get(f"{f.url}/api/v1/agvs", timeout=5).json()["agvs"].get(AGV, {})
            return {"laser", "fusion", "safety", "sim-agv"} <= set(a)

        wait_for(up, 60, "the AGV stack to be alive")
        # seed: decisions through the safety service, outcomes as the AGV would report them
        # (at least one with a pallet: the laser elaborates a new scan every 0.5 s, so a
        # station where one scan misses the pallet still yields one within the deadline)
        answered: list[dict] = []
        deadline = time.monotonic() + 45
        while time.monotonic() < deadline and (
            len(answered) < 3 or not any(x["flags"]["pallet"] for x in answered)
        ):
            dd = pick(f.url)
            if any(r.startswith("unavailable") for r in dd["reasons"]):
                time.sleep(0.5)  # identifications not flowing yet
                continue
            answered.append(dd)
            time.sleep(0.3)
        with_pallet = [x for x in answered if x["flags"]["pallet"]][:1]
        seeded = with_pallet + [x for x in answered if x not in with_pallet][: 3 - len(with_pallet)]
        assert len(seeded) == 3, "the stack never answered with identifications"
        for dd, result in zip(seeded, ("picked", "impact", "aborted"), strict=True):
            r = httpx.post(f"{f.url}/api/v1/agvs/{AGV}/outcomes",
                           json={"decision_id": dd["id"], "result": result}, timeout=10)
            assert r.status_code == 201, r.text
        f.seeded, f.answered = seeded, answered
        f.outcomes = {dd["id"]: r for dd, r in zip(seeded, ("picked", "impact", "aborted"),
                                                   strict=True)}
        yield f
    finally:
        f.stop()
        for p in sorted(d.glob("*.log")):
            print(f"--- {p.name}\n{p.read_text(errors='replace')[-1200:]}", file=sys.stderr)


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    from playwright.sync_api import sync_playwright

    if not Path(CHROMIUM).is_file():
        pytest.fail(f"{CHROMIUM} missing: `make test` installs Debian chromium (mk/dashboard.mk)")
    profile = tmp_path_factory.mktemp("chromium-profile")
    with sync_playwright() as p:
        ctx = p.chromium.launch_persistent_context(
            str(profile), executable_path=CHROMIUM, args=ARGS, headless=True,
            viewport={"width": 1366, "height": 768}, timezone_id="Europe/Rome",
        )
        yield ctx
        ctx.close()
    shutil.rmtree(profile, ignore_errors=True)


@pytest.fixture()
def page(browser):
    """A tab that records console errors and uncaught exceptions; none may occur."""
    pg = browser.new_page()
    errors: list[str] = []
    pg.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    pg.on("pageerror", lambda e: errors.append(f"uncaught: {e}"))
    pg.errors = errors
    yield pg
    pg.close()
    assert errors == [], f"browser console errors: {errors}"


def shot(pg, name: str) -> None:
    if SHOTS:
        Path(SHOTS).mkdir(parents=True, exist_ok=True)
        pg.screenshot(path=str(Path(SHOTS) / f"{name}.png"), full_page=True)


def pct(v: float | None) -> str:
    """The dashboard's percent format (app.js FS.pct), restated to check the text."""
    if v is None:
        return "—"
    if v == 0:
        return "0 %"
    if v == 1:
        return "100 %"
    for d in range(1, 5):  # JS toFixed: exact binary value, ties away from zero
        s = str(Decimal(100 * v).quantize(Decimal(10) ** -d, ROUND_HALF_UP))
        if float(s) not in (0.0, 100.0):
            return s + " %"
    return ("> 99.9999" if v > 0.5 else "< 0.0001") + " %"


def api_value(k: dict, key: str):
    if key.startswith("latency_"):
        return k["latency_ms"][key.split("_")[1]]
    return k[key]


def test_overview_shows_the_kpis_of_the_api(stack, page):
    page.goto(f"{stack.url}/?window=1h")
    page.wait_for_selector("body[data-loaded='1']", timeout=30_000)
    shown = page.eval_on_selector_all(
        "[data-kpi][data-scope]",
        "els => els.map(e => [e.dataset.scope, e.dataset.kpi, e.dataset.raw, e.textContent])",
    )
    api = httpx.get(f"{stack.url}/api/v1/kpis?window=1h", timeout=10).json()
    assert api["fleet"]["requests"] >= 3 and api["fleet"]["picks_with_outcome"] >= 0
    scopes = {s for s, *_ in shown}
    assert scopes == {"fleet", *api["agvs"]}, scopes
    checked = 0
    for scope, key, raw, text in shown:
        k = api["fleet"] if scope == "fleet" else api["agvs"][scope]
        want = api_value(k, key)
        got = json.loads(raw)
        if want is None:
            assert got is None and text == "—", (scope, key, text)
        else:
            assert got == pytest.approx(want, rel=1e-12), (scope, key)
            if key in ("requests",):
                assert text.replace(",", "") == str(want)
            elif key.startswith("latency_"):
                assert text.endswith(" ms") and float(text.split()[0]) == pytest.approx(
                    want, abs=0.051 if want < 100 else 0.51)
            else:
                assert text == pct(want), (scope, key, text)
        checked += 1
    assert checked >= 2 * 9
    # outcomes make the identification ratio real (one picked, one impact reported)
    fleet = api["fleet"]
    ident = page.locator("#fleet-cards .card").filter(has_text="Identification ratio")
    if fleet["identifications"]:
        assert fleet["true_identifications"] + fleet["false_identifications"] >= 1
    else:  # the laser found no pallet: the page says so instead of showing 0 %
        assert "no identifications yet" in ident.text_content()
    card = page.locator("#fleet-cards .card").filter(has_text="Pick success")
    if fleet["picks_with_outcome"] == 0:  # no PICK decision (e.g. no camera): say so, not 0 %
        assert "no pick outcomes reported yet" in card.text_content()
    else:
        assert pct(fleet["pick_success_rate"]) in card.text_content()
    # liveliness of the AGV's services and the impact alert (limit 0 %) are on the page
    states = page.eval_on_selector_all(
        f"[data-agv='{AGV}'][data-service]", "els => els.map(e => [e.dataset.service, "
        "e.dataset.state])")
    assert dict(states)["laser"] == "up" and dict(states)["safety"] == "up"
    if fleet["outcomes"]["impact"]:
        assert page.locator("[data-alert='impact_rate']").count() >= 1  # limit is 0 %
    assert page.locator("#chart-ratios .main-svg").count() >= 1  # Plotly drew the chart
    shot(page, "overview")


def test_new_decision_appears_in_the_live_feed_within_2_s(stack, page):
    page.goto(f"{stack.url}/live")
    page.wait_for_selector("#feed-state[data-state='live']", timeout=20_000)
    last = stack.answered[-1]  # the backlog shows what was logged before the page opened
    page.wait_for_selector(f"tr[data-id='{last['id']}']", timeout=5_000)
    d = pick(stack.url)
    t0 = time.monotonic()
    row = page.wait_for_selector(f"tr[data-id='{d['id']}']", timeout=2_000)
    dt = time.monotonic() - t0
    print(f"decision {d['id']} in the feed {dt * 1e3:.0f} ms after the HTTP reply")
    assert d["decision"] in row.text_content()
    assert page.locator("tbody tr[data-id]").first.get_attribute("data-id") == d["id"]
    # server-side filter: a decision type that was not issued shows only the empty state
    other = next(x for x in ("PICK", "APPROACH", "REJECT", "NO_PALLET") if x != d["decision"]
                 and all(s["decision"] != x for s in stack.answered))
    page.select_option("#f-decision", other)
    page.wait_for_selector("#feed-state[data-state='live']", timeout=10_000)
    page.wait_for_selector("tr.placeholder", timeout=5_000)
    assert page.locator("tr[data-id]").count() == 0
    page.select_option("#f-decision", "")
    page.wait_for_selector(f"tr[data-id='{d['id']}']", timeout=5_000)
    shot(page, "live")


def test_decision_detail_renders_its_four_pictures(stack, page):
    with_pallet = [d for d in stack.seeded if d["flags"]["pallet"]]
    assert with_pallet, f"no seeded decision identified a pallet: {stack.seeded[0]['reasons']}"
    d = with_pallet[0]
    page.goto(f"{stack.url}/decisions/{d['id']}")
    page.wait_for_selector("body[data-loaded='1']", timeout=90_000)
    pics = page.eval_on_selector_all(
        "figure[data-picture]",
        "fs => fs.map(f => { const i = f.querySelector('img'); return [f.dataset.picture, "
        "i ? i.complete && i.naturalWidth : 0]; })",
    )
    assert [n for n, _ in pics] == ["camera", "scan", "chain", "region"]
    assert all(w > 300 for _, w in pics), pics
    assert d["decision"] in page.locator("#title").text_content()
    assert stack.outcomes[d["id"]] in page.locator("#inputs").text_content()  # its outcome
    shot(page, "decision")


def test_map_and_qualification_pages_load_cleanly(stack, page):
    page.goto(f"{stack.url}/map")
    page.wait_for_selector("body[data-loaded='1']", timeout=30_000)
    assert page.locator("#map .main-svg").count() >= 1
    assert AGV in page.locator("#map").text_content()  # the AGV's pose is drawn, named
    shot(page, "map")
    page.goto(f"{stack.url}/qualification")
    page.wait_for_selector("body[data-loaded='1']", timeout=30_000)
    shot(page, "qualification")
